//! The simulator: motion, geometry, rendering, the recording and the truth file.

use gyrocal_core::attitude::{euler_to_matrix, screen_spots};
use gyrocal_core::spot::{SimSpot, noiseless, render_spots};
use gyrocal_io::files::rig::Rig;
use gyrocal_mcap::schemas::LitMarker;
use gyrocal_mcap::{DecodeLimits, MessageFilter, Recording, decode_grey};
use gyrocal_sim::{
    Blob, Motion, MotionOptions, Pixels, SimOptions, image_spot, read_truth, render_camera_image,
    screen_blob, simulate,
};
use nalgebra::{Matrix3, Vector2, Vector3};
use rand::SeedableRng;
use rand::rngs::StdRng;
use std::path::Path;

fn quick(seed: u64) -> SimOptions {
    SimOptions {
        seed,
        duration_s: 0.5,
        rate_hz: 40.0,
        ..SimOptions::default()
    }
}

fn run(rig: &Rig, opts: &SimOptions, dir: &Path, name: &str) -> gyrocal_sim::Truth {
    let rec = dir.join(format!("{name}.mcap"));
    let truth = dir.join(format!("{name}.truth.json"));
    let mut calls = 0;
    let t = simulate(rig, opts, &rec, &truth, false, &mut |_| calls += 1).unwrap();
    assert_eq!(calls as usize, t.frames.len() + t.calibration_frames.len());
    t
}

#[test]
fn body_rate_matches_the_attitude_derivative() {
    let m = Motion::random(&MotionOptions::default(), &mut StdRng::seed_from_u64(4));
    for &t in &[0.0, 1.3, 7.9] {
        let s = m.state(t);
        assert_eq!(
            s.matrix,
            euler_to_matrix(s.angles[0], s.angles[1], s.angles[2])
        );
        let h = 1e-5;
        let db = (m.state(t + h).matrix - m.state(t - h).matrix) / (2.0 * h);
        let w = -db * s.matrix.transpose();
        let w = Vector3::new(w[(2, 1)], w[(0, 2)], w[(1, 0)]);
        assert!((w - s.rate_body).norm() < 1e-8, "{w} vs {}", s.rate_body);
        let dv = (m.state(t + h).origin - m.state(t - h).origin) / (2.0 * h);
        assert!((dv - s.velocity).norm() < 1e-5);
    }
    // The motion stays within the ranges.
    let o = MotionOptions::default();
    for i in 0..2000 {
        let s = m.state(f64::from(i) * 0.01);
        assert!(
            s.angles[0].abs() <= o.yaw_rad
                && s.angles[1].abs() <= o.pitch_rad
                && s.angles[2].abs() <= o.roll_rad
        );
    }
}

#[test]
fn spots_agree_with_the_core() {
    let rig = Rig::paper();
    let m = Motion::random(&MotionOptions::default(), &mut StdRng::seed_from_u64(9));
    for i in 0..50 {
        let s = m.state(f64::from(i) * 0.2);
        let (spots, inside) = rig.beam_spots(&s.matrix, &s.origin, 20.0).unwrap();
        let core = screen_spots(&s.matrix, &s.origin, 20.0, &rig.beams.geometry(), 3500.0).unwrap();
        for k in 0..4 {
            assert!(
                (spots[k] - core[k]).norm() < 1e-6,
                "{k}: {} vs {}",
                spots[k],
                core[k]
            );
            let on = spots[k].y.abs() <= 3500.0 && spots[k].z.abs() <= 3000.0;
            assert_eq!(inside[k], on);
        }
    }
}

#[test]
fn recording_reads_back_with_expected_topics_and_truth() {
    let dir = tempfile::tempdir().unwrap();
    let rig = Rig::paper_binned(8);
    let opts = quick(3);
    let truth = run(&rig, &opts, dir.path(), "a");
    let n_markers = rig.markers.len();
    assert_eq!(truth.calibration_frames.len(), n_markers);
    assert_eq!(truth.frames.len(), 20);
    let back = read_truth(&dir.path().join("a.truth.json")).unwrap();
    assert!(back.frames == truth.frames, "frames differ after JSON");
    assert!(
        back.calibration_frames == truth.calibration_frames,
        "calibration frames differ after JSON"
    );
    assert!(
        back.motion == truth.motion && back.options == truth.options && back.rig == truth.rig,
        "motion, options or rig differ"
    );
    for (a, b) in back.cameras.iter().zip(&truth.cameras) {
        assert!(
            (a.camera.camera.rotation - b.camera.camera.rotation).amax() < 1e-15
                && a.camera.camera.f == b.camera.camera.f
        );
    }
    let recording = Recording::open(dir.path().join("a.mcap")).unwrap();
    let summary = recording.summary().unwrap();
    for c in &rig.cameras {
        let t = summary.topic(&c.topic).unwrap();
        assert_eq!(t.message_count, (n_markers + 20) as u64);
        assert_eq!(t.schema_name, "sensor_msgs/msg/Image");
    }
    assert_eq!(
        summary.topic(&rig.topics.marker).unwrap().message_count,
        n_markers as u64
    );
    assert!(summary.topic(&rig.topics.gyro).is_none());
    assert_eq!(summary.topics.len(), rig.cameras.len() + 1);
    // Marker messages announce the truth's markers at the frames' times.
    let msgs: Vec<_> = recording
        .messages(&MessageFilter::all().topic(rig.topics.marker.clone()))
        .unwrap()
        .map(Result::unwrap)
        .collect();
    for (m, t) in msgs.iter().zip(&truth.calibration_frames) {
        let lit = LitMarker::decode(m).unwrap();
        assert_eq!(
            (lit.stamp_ns, lit.marker_id, m.log_time),
            (t.stamp_ns, t.marker_id, t.stamp_ns)
        );
    }
    // Every camera sees ~40+ markers in the calibration sequence.
    for c in &rig.cameras {
        let seen = truth
            .calibration_frames
            .iter()
            .filter(|f| f.pixels.contains_key(&c.id))
            .count();
        assert!(seen >= 42, "{}: {seen}", c.id);
    }
    // Truth pixels are the projections of the truth spots by the true cameras.
    for f in &truth.frames {
        for (tc, rc) in truth.cameras.iter().zip(&rig.cameras) {
            let px = f.pixels[&tc.id];
            for k in 0..4 {
                let on_its_screen = rc.watches.spot_indices().contains(&k) && f.on_screen[k];
                match px[k] {
                    Some(p) => {
                        assert!(on_its_screen);
                        let q = tc
                            .camera
                            .camera
                            .project(&Vector3::from(f.spots_mm[k]))
                            .unwrap();
                        assert!((q.x - p[0]).abs() < 1e-9 && (q.y - p[1]).abs() < 1e-9);
                    }
                    None => assert!(
                        !on_its_screen
                            || tc
                                .camera
                                .camera
                                .project(&Vector3::from(f.spots_mm[k]))
                                .is_err()
                            || {
                                let q = tc
                                    .camera
                                    .camera
                                    .project(&Vector3::from(f.spots_mm[k]))
                                    .unwrap();
                                q.x < -0.5 || q.y < -0.5 || q.x > 159.5 || q.y > 127.5
                            }
                    ),
                }
            }
        }
        let s = Motion::state(&truth.motion, f.t_s);
        assert_eq!(s.angles, f.angles_rad);
    }
    // Images: mono8 of the camera's size, stamped with the frame time.
    let imgs: Vec<_> = recording
        .messages(&MessageFilter::all().topic("/cam1/image"))
        .unwrap()
        .map(Result::unwrap)
        .collect();
    let last = imgs.last().unwrap();
    assert_eq!(last.log_time, truth.frames.last().unwrap().stamp_ns);
    let g = decode_grey(last, &DecodeLimits::default()).unwrap();
    assert_eq!((g.width(), g.height(), g.bit_depth()), (160, 128, 8));
    // Nothing is overwritten without force.
    let e = simulate(
        &rig,
        &opts,
        &dir.path().join("a.mcap"),
        &dir.path().join("b.json"),
        false,
        &mut |_| (),
    )
    .unwrap_err();
    assert!(e.to_string().contains("--force"), "{e}");
}

#[test]
fn reproducible() {
    let dir = tempfile::tempdir().unwrap();
    let rig = Rig::paper_binned(8);
    let opts = SimOptions {
        duration_s: 0.2,
        frames_per_marker: 0,
        ..quick(11)
    };
    let a = run(&rig, &opts, dir.path(), "a");
    let b = run(&rig, &opts, dir.path(), "b");
    assert_eq!(a.frames, b.frames);
    let ra = std::fs::read(dir.path().join("a.mcap")).unwrap();
    let rb = std::fs::read(dir.path().join("b.mcap")).unwrap();
    assert_eq!(ra, rb, "same seed, same bytes");
    let c = run(&rig, &SimOptions { seed: 12, ..opts }, dir.path(), "c");
    assert_ne!(a.frames, c.frames);
}

#[test]
fn spots_off_the_screen_are_not_rendered() {
    // Yaw up to 80 deg sends the spots off the screens' sides.
    let dir = tempfile::tempdir().unwrap();
    let rig = Rig::paper_binned(8);
    let opts = SimOptions {
        noise: false,
        frames_per_marker: 0,
        duration_s: 2.0,
        rate_hz: 20.0,
        motion: MotionOptions {
            yaw_rad: 80f64.to_radians(),
            min_hz: 0.2,
            ..MotionOptions::default()
        },
        ..quick(5)
    };
    let truth = run(&rig, &opts, dir.path(), "off");
    let background = {
        let m = opts.sensor_model();
        (m.black_level_dn + m.background_e / m.gain_e_per_dn).round() as u16
    };
    let recording = Recording::open(dir.path().join("off.mcap")).unwrap();
    let mut checked = (0, 0);
    for (ci, (tc, rc)) in truth.cameras.iter().zip(&rig.cameras).enumerate() {
        let imgs: Vec<_> = recording
            .messages(&MessageFilter::all().topic(rc.topic.clone()))
            .unwrap()
            .map(Result::unwrap)
            .collect();
        for (f, msg) in truth.frames.iter().zip(&imgs) {
            let g = decode_grey(msg, &DecodeLimits::default()).unwrap();
            for k in rc.watches.spot_indices() {
                let Ok(q) = tc.camera.camera.project(&Vector3::from(f.spots_mm[k])) else {
                    continue;
                };
                let (u, v) = (q.x.round(), q.y.round());
                if u < 0.0 || v < 0.0 || u > 159.0 || v > 127.0 {
                    continue;
                }
                let value = g.get(u as u32, v as u32).unwrap();
                if f.on_screen[k] {
                    assert!(
                        value > background + 20,
                        "cam {ci}: visible spot {k} too faint: {value}"
                    );
                    checked.0 += 1;
                } else {
                    assert_eq!(f.pixels[&tc.id][k], None);
                    assert_eq!(value, background, "cam {ci}: off-screen spot {k} rendered");
                    checked.1 += 1;
                }
            }
        }
    }
    assert!(checked.0 > 10 && checked.1 > 3, "{checked:?}");
}

#[test]
fn rendering_8_and_16_bit_with_saturation() {
    let rig = Rig::paper_binned(8);
    let cam = rig.cameras[0].model.unwrap();
    let centre = Vector3::new(3500.0, 0.0, 0.0);
    let axes = rig.screen2.axes();
    for bits in [8u8, 16] {
        let opts = SimOptions {
            bit_depth: bits,
            noise: false,
            ..SimOptions::default()
        };
        let m = opts.sensor_model();
        let full = if bits == 8 { 255 } else { 65535 };
        assert_eq!(m.full_scale_dn, full);
        let bright = screen_blob(centre, axes, 30.0, 1e9);
        let faint = Blob {
            centre_mm: Vector3::new(3500.0, 1500.0, 1000.0),
            covariance_mm2: Matrix3::identity() * 900.0,
            electrons: 2000.0,
        };
        let px = render_camera_image(
            &cam,
            &[bright, faint],
            &opts,
            0,
            &mut StdRng::seed_from_u64(1),
        );
        let values: Vec<u32> = match px {
            Pixels::U8(p) if bits == 8 => p.into_iter().map(u32::from).collect(),
            Pixels::U16(p) if bits == 16 => p.into_iter().map(u32::from).collect(),
            _ => panic!("wrong bit depth"),
        };
        assert_eq!(values.len(), 160 * 128);
        let max = *values.iter().max().unwrap();
        assert_eq!(max, u32::from(full), "saturated at full scale");
        let saturated = values.iter().filter(|&&v| v == u32::from(full)).count();
        assert!(saturated > 4, "{saturated}");
        let bg = (m.black_level_dn + m.background_e / m.gain_e_per_dn).round() as u32;
        assert_eq!(values[0], bg);
        // The faint blob is above background but unsaturated.
        let p = cam.project(&Vector3::new(3500.0, 1500.0, 1000.0)).unwrap();
        let v = values[p.y.round() as usize * 160 + p.x.round() as usize];
        assert!(v > bg && v < u32::from(full), "{v}");
        // With noise, the background scatters around its mean by the expected amount.
        let noisy = SimOptions {
            noise: true,
            ..opts
        };
        let px = render_camera_image(&cam, &[], &noisy, 0, &mut StdRng::seed_from_u64(2));
        let vals: Vec<f64> = match px {
            Pixels::U8(p) => p.into_iter().map(f64::from).collect(),
            Pixels::U16(p) => p.into_iter().map(f64::from).collect(),
        };
        let mean = vals.iter().sum::<f64>() / vals.len() as f64;
        let sd = (vals.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / vals.len() as f64).sqrt();
        let expect = m.background_noise_e() / m.gain_e_per_dn;
        assert!(
            (mean - m.background_dn()).abs() < 0.05 + 0.01 * expect,
            "{mean}"
        );
        if bits == 16 {
            assert!((sd / expect - 1.0).abs() < 0.05, "{sd} vs {expect}");
        }
    }
}

/// Standard normal distribution function (Abramowitz & Stegun 7.1.26, error < 1e-7): an
/// evaluation independent of the renderer's.
fn normal_cdf(z: f64) -> f64 {
    let x = z.abs() / std::f64::consts::SQRT_2;
    let t = 1.0 / (1.0 + 0.327_591_1 * x);
    let poly = t
        * (0.254_829_592
            + t * (-0.284_496_736
                + t * (1.421_413_741 + t * (-1.453_152_027 + t * 1.061_405_429))));
    let erfc = poly * (-x * x).exp();
    if z >= 0.0 {
        1.0 - 0.5 * erfc
    } else {
        0.5 * erfc
    }
}

/// The model's probability of every DN `0..=full` for a pixel of background charge only:
/// Poisson shot noise (exact below a mean of 30 electrons, else Gaussian) plus Gaussian read
/// noise, `round(black + charge / gain)` clamped to `[0, full]`.
fn background_pmf(opts: &SimOptions) -> Vec<f64> {
    let m = opts.sensor_model();
    let (bg, gain, read) = (m.background_e, m.gain_e_per_dn, m.read_noise_e);
    let full = usize::from(m.full_scale_dn);
    // (weight, mean DN, standard deviation DN) of the value before rounding.
    let components: Vec<(f64, f64, f64)> = if bg < 30.0 {
        let mut p = (-bg).exp();
        (0..200)
            .map(|n| {
                let c = (p, m.black_level_dn + f64::from(n) / gain, read / gain);
                p *= bg / f64::from(n + 1);
                c
            })
            .collect()
    } else {
        vec![(1.0, m.background_dn(), (bg + read * read).sqrt() / gain)]
    };
    let mut pmf = vec![0.0; full + 1];
    for (w, c, s) in components {
        let lo = (c - 15.0 * s - 1.0).floor().clamp(0.0, full as f64) as usize;
        let hi = (c + 15.0 * s + 1.0).ceil().clamp(0.0, full as f64) as usize;
        for k in lo..=hi {
            let below = |edge: f64| normal_cdf((edge - c) / s);
            let a = if k == 0 { 0.0 } else { below(k as f64 - 0.5) };
            let b = if k == full {
                1.0
            } else {
                below(k as f64 + 0.5)
            };
            pmf[k] += w * (b - a);
        }
    }
    pmf
}

/// Checks the background of a spotless full-resolution image (1.3 Mpixel, fixed seed) against
/// the model's distribution: mean and variance within 5 standard errors, and a chi-square test
/// on the histogram (bins merged to >= 10^4 expected counts, well above the inverse-CDF
/// table's rounding of the probabilities to 2^-16, 20 counts).
fn check_background(opts: &SimOptions, seed: u64) {
    let cam = Rig::paper().cameras[0].model.unwrap();
    let values: Vec<usize> =
        match render_camera_image(&cam, &[], opts, 0, &mut StdRng::seed_from_u64(seed)) {
            Pixels::U8(p) => p.into_iter().map(usize::from).collect(),
            Pixels::U16(p) => p.into_iter().map(usize::from).collect(),
        };
    let pmf = background_pmf(opts);
    let n = values.len() as f64;
    let mut hist = vec![0u64; pmf.len()];
    for &v in &values {
        hist[v] += 1;
    }
    let moment = |f: &dyn Fn(f64) -> f64| -> f64 {
        pmf.iter().enumerate().map(|(k, p)| p * f(k as f64)).sum()
    };
    let mean = moment(&|k| k);
    let var = moment(&|k| (k - mean).powi(2));
    let m4 = moment(&|k| (k - mean).powi(4));
    let sample_mean = values.iter().sum::<usize>() as f64 / n;
    let sample_var = values
        .iter()
        .map(|&v| (v as f64 - sample_mean).powi(2))
        .sum::<f64>()
        / (n - 1.0);
    let label = format!(
        "{} bit, background {} e, read {} e, black {} e",
        opts.bit_depth, opts.background_e, opts.read_noise_e, opts.black_level_e
    );
    assert!(
        (sample_mean - mean).abs() < 5.0 * (var / n).sqrt(),
        "{label}: mean {sample_mean} vs {mean}"
    );
    assert!(
        (sample_var - var).abs() < 5.0 * ((m4 - var * var) / n).sqrt(),
        "{label}: variance {sample_var} vs {var}"
    );
    let (mut chi2, mut groups) = (0.0, 0);
    let (mut expected, mut observed) = (0.0, 0.0);
    let mut rest = n;
    for (k, (&p, &h)) in pmf.iter().zip(&hist).enumerate() {
        expected += p * n;
        observed += h as f64;
        rest -= p * n;
        // Close a group at 10^4 expected counts unless the rest would be short of that.
        if (expected >= 1e4 && rest >= 1e4) || k + 1 == pmf.len() {
            chi2 += (observed - expected).powi(2) / expected;
            groups += 1;
            (expected, observed) = (0.0, 0.0);
        }
    }
    // Critical value at p = 1e-5 (Wilson-Hilferty), for the fixed seed.
    let dof = f64::from(groups - 1);
    let h = 2.0 / (9.0 * dof);
    let critical = dof * (1.0 - h + 4.265 * h.sqrt()).powi(3);
    assert!(
        groups >= 3 && chi2 < critical,
        "{label}: chi-square {chi2} over {groups} groups (critical {critical})"
    );
}

#[test]
fn background_follows_the_noise_model() {
    let noisy = |bits: u8, background_e: f64, read_noise_e: f64, black_level_e: f64| SimOptions {
        bit_depth: bits,
        background_e,
        read_noise_e,
        black_level_e,
        ..SimOptions::default()
    };
    // The defaults: 0.45 DN of noise at 8 bits, 115 DN at 16.
    check_background(&noisy(8, 1000.0, 15.0, 400.0), 1);
    check_background(&noisy(16, 1000.0, 15.0, 400.0), 2);
    // Near full scale: a fifth of the pixels saturate at 255.
    check_background(&noisy(8, 19_850.0, 15.0, 0.0), 3);
}

#[test]
fn small_background_follows_the_exact_poisson() {
    let noisy = |background_e: f64, read_noise_e: f64, black_level_e: f64| SimOptions {
        bit_depth: 16,
        background_e,
        read_noise_e,
        black_level_e,
        ..SimOptions::default()
    };
    // 3.3 DN per electron and 1.3 DN of read noise: a comb, one tooth per electron count,
    // which a Gaussian approximation would smear out.
    check_background(&noisy(8.0, 0.4, 400.0), 4);
    // No black level: a quarter of the pixels clamp at 0.
    check_background(&noisy(20.0, 30.0, 0.0), 5);
}

#[test]
fn noiseless_image_equals_the_whole_image_render() {
    let rig = Rig::paper_binned(4);
    let cam = rig.cameras[0].model.unwrap();
    let (w, h) = (cam.sensor.width as usize, cam.sensor.height as usize);
    // Lit markers imaged at chosen pixels: an overlapping pair, on two corners, and off the
    // right edge with light reaching in.
    let at = |u: f64, v: f64, sigma_mm: f64| {
        let ray = cam.back_project(&Vector2::new(u, v));
        Blob {
            centre_mm: ray.origin + ray.direction * 3000.0,
            covariance_mm2: Matrix3::identity() * (sigma_mm * sigma_mm),
            electrons: 2e5,
        }
    };
    let blobs = [
        at(100.3, 80.7, 15.0),
        at(103.1, 82.2, 25.0),
        at(-1.5, 0.4, 15.0),
        at(319.8, 255.9, 15.0),
        at(w as f64 + 2.5, 128.0, 30.0),
    ];
    let spots: Vec<SimSpot> = blobs.iter().filter_map(|b| image_spot(&cam, b)).collect();
    assert_eq!(spots.len(), blobs.len());
    for bits in [8, 16] {
        let opts = SimOptions {
            bit_depth: bits,
            noise: false,
            ..SimOptions::default()
        };
        let model = opts.sensor_model();
        let fast = render_camera_image(&cam, &blobs, &opts, 0, &mut StdRng::seed_from_u64(1));
        let same = match fast {
            Pixels::U8(p) => {
                let mut full = vec![0u8; w * h];
                render_spots(&mut full, w, h, w, &spots, &model, &mut noiseless).unwrap();
                p == full
            }
            Pixels::U16(p) => {
                let mut full = vec![0u16; w * h];
                render_spots(&mut full, w, h, w, &spots, &model, &mut noiseless).unwrap();
                p == full
            }
        };
        assert!(same, "{bits} bit");
    }
}

#[test]
fn options_without_a_gyro_keep_their_json_form() {
    // No gyro: no `gyro` key, so truth files from before the gyro read and write unchanged.
    let plain = serde_json::to_value(SimOptions::default()).unwrap();
    assert!(plain.get("gyro").is_none(), "{plain}");
    let back: SimOptions = serde_json::from_value(plain).unwrap();
    assert_eq!(back, SimOptions::default());
    // With one, it round-trips (preset errors drawn for the seed).
    let with = SimOptions {
        gyro: Some(gyrocal_sim::GyroOptions::preset_drawn(
            gyrocal_sim::GyroGrade::Tactical,
            4,
        )),
        ..SimOptions::default()
    };
    let text = serde_json::to_string(&with).unwrap();
    assert_eq!(serde_json::from_str::<SimOptions>(&text).unwrap(), with);
}
