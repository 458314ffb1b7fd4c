//! The simulated gyro: its model, stamps, messages, noise (Allan levels), quantisation and
//! saturation, options, and its independence from the images.

use gyrocal_io::files::rig::Rig;
use gyrocal_mcap::{Decoded, MessageFilter, Recording, decode};
use gyrocal_sim::{
    Compression, GM_ALLAN_PEAK, GM_ALLAN_PEAK_TAU, GyroGrade, GyroOptions, SimOptions, Truth,
    gauss_markov_allan_deviation, gyro_noise, gyro_truth_rate, read_truth, simulate,
};
use std::path::Path;

fn run(rig: &Rig, opts: &SimOptions, dir: &Path, name: &str) -> Truth {
    simulate(
        rig,
        opts,
        &dir.join(format!("{name}.mcap")),
        &dir.join(format!("{name}.truth.json")),
        false,
        &mut |_| (),
    )
    .unwrap()
}

/// A short, small, noiseless recording (the paper rig binned 8 x 8) with `gyro`.
fn quick(gyro: GyroOptions, frames_per_marker: u32) -> SimOptions {
    SimOptions {
        seed: 7,
        duration_s: 0.5,
        rate_hz: 40.0,
        frames_per_marker,
        noise: false,
        gyro: Some(gyro),
        ..SimOptions::default()
    }
}

/// The IMU messages on `topic`: (log time, decoded message).
fn imu_messages(path: &Path, topic: &str) -> Vec<(u64, gyrocal_mcap::Imu)> {
    let recording = Recording::open(path).unwrap();
    recording
        .messages(&MessageFilter::all().topic(topic))
        .unwrap()
        .map(|m| {
            let m = m.unwrap();
            match decode(&m).unwrap() {
                Decoded::Imu(imu) => (m.log_time, imu),
                other => panic!("not an IMU message: {other:?}"),
            }
        })
        .collect()
}

fn stamp_ns(imu: &gyrocal_mcap::Imu) -> u64 {
    u64::try_from(imu.header.stamp.as_nanos()).unwrap()
}

/// Overlapping Allan deviation of rate samples `y` at interval `h`, cluster of `m` samples.
fn allan(y: &[f64], h: f64, m: usize) -> f64 {
    let mut theta = Vec::with_capacity(y.len() + 1);
    theta.push(0.0);
    for &v in y {
        theta.push(theta.last().unwrap() + v * h);
    }
    let n = theta.len();
    assert!(n > 2 * m + 1);
    let tau = m as f64 * h;
    let sum: f64 = (0..n - 2 * m)
        .map(|k| (theta[k + 2 * m] - 2.0 * theta[k + m] + theta[k]).powi(2))
        .sum();
    (sum / (2.0 * tau * tau * (n - 2 * m) as f64)).sqrt()
}

/// The Allan deviation at `m` samples averaged over the three axes' variances.
fn allan3(series: &[[f64; 3]], h: f64, m: usize) -> f64 {
    let var: f64 = (0..3)
        .map(|i| {
            let y: Vec<f64> = series.iter().map(|s| s[i]).collect();
            allan(&y, h, m).powi(2)
        })
        .sum::<f64>()
        / 3.0;
    var.sqrt()
}

/// A gyro with only the given noise (no fixed errors, no quantisation), 100 Hz.
fn noise_only(arw: f64, bi: f64, tau_c: f64, rrw: f64) -> GyroOptions {
    GyroOptions {
        rate_hz: 100.0,
        arw_rad_sqrt_s: arw,
        bias_instability_rad_s: bi,
        bias_correlation_s: tau_c,
        rrw_rad_s_sqrt_s: rrw,
        ..GyroOptions::default()
    }
}

#[test]
fn noise_free_gyro_is_its_rate_model_at_the_camera_time() {
    let dir = tempfile::tempdir().unwrap();
    let rig = Rig::paper_binned(8);
    let gyro = GyroOptions {
        start_delay_s: 0.0031,
        lsb: 0.0,
        range: 100.0,
        ..GyroOptions::preset(GyroGrade::Consumer).without_noise()
    };
    let opts = quick(gyro, 1);
    let truth = run(&rig, &opts, dir.path(), "g");
    let gt = truth.gyro.as_ref().unwrap();
    assert_eq!(gt.options, gyro);
    assert_eq!(gt.topic, rig.topics.gyro);
    assert!(read_truth(&dir.path().join("g.truth.json")).unwrap() == truth);

    // Count: the recording's frames span frames / rate_hz seconds, less the start delay.
    let frames = (truth.calibration_frames.len() + truth.frames.len()) as f64;
    assert!(truth.calibration_frames.len() > 40);
    let expect = ((frames / opts.rate_hz - gyro.start_delay_s) * gyro.rate_hz).ceil() as u64;
    let msgs = imu_messages(&dir.path().join("g.mcap"), &rig.topics.gyro);
    assert_eq!(msgs.len() as u64, expect);
    assert_eq!(gt.samples, expect);

    // K, G and B, the asymmetry, nonlinearity and g-squared terms by hand, no nalgebra.
    let (k, g, b) = (gyro.k, gyro.g_sensitivity, gyro.bias);
    let (a, n2, n3, d) = (
        gyro.asymmetry,
        gyro.nonlinearity_quadratic,
        gyro.nonlinearity_cubic,
        gyro.g_squared,
    );
    let start = opts.start_time_ns;
    let mut worst: f64 = 0.0;
    for (i, (log_time, imu)) in msgs.iter().enumerate() {
        let stamp = stamp_ns(imu);
        let delay_ns = (gyro.start_delay_s * 1e9).round() as u64;
        let nominal = start + delay_ns + (i as u64 * 2_500_000);
        assert!(
            stamp.abs_diff(nominal) <= 1,
            "sample {i}: {stamp} vs {nominal}"
        );
        assert_eq!(
            stamp,
            start + ((gyro.start_delay_s + i as f64 / 400.0) * 1e9).round() as u64
        );
        assert_eq!(*log_time, stamp, "log time is the gyro stamp");
        assert_eq!(imu.header.frame_id, "gyro");
        assert_eq!(imu.orientation_covariance[0], -1.0);
        assert_eq!(imu.linear_acceleration_covariance[0], -1.0);
        assert_eq!(
            [
                imu.linear_acceleration.x,
                imu.linear_acceleration.y,
                imu.linear_acceleration.z
            ],
            [0.0; 3]
        );
        assert_eq!(imu.angular_velocity_covariance, [0.0; 9]);
        // The instant on the camera clock, from the first frame.
        let t = (stamp - start) as f64 / 1e9 + gyro.clock_offset_s;
        let s = truth.motion.state(t);
        let w = [s.rate_body.x, s.rate_body.y, s.rate_body.z];
        let f = [0, 1, 2].map(|r| s.matrix[(r, 2)] * gyro.gravity);
        let got = [
            imu.angular_velocity.x,
            imu.angular_velocity.y,
            imu.angular_velocity.z,
        ];
        let recomputed = gyro_truth_rate(&truth, stamp).unwrap();
        let p = [
            f[0] * f[0],
            f[1] * f[1],
            f[2] * f[2],
            f[0] * f[1],
            f[0] * f[2],
            f[1] * f[2],
        ];
        for r in 0..3 {
            let mut want = b[r] + a[r] * w[r].abs() + n2[r] * w[r] * w[r] + n3[r] * w[r].powi(3);
            for c in 0..3 {
                want += k[r][c] * w[c] + g[r][c] * f[c];
            }
            for (dc, pc) in d[r].iter().zip(p) {
                want += dc * pc;
            }
            worst = worst.max((got[r] - want).abs());
            assert!((got[r] - want).abs() < 1e-12, "sample {i} axis {r}");
            assert!((recomputed[r] - want).abs() < 1e-12);
        }
    }
    // The motion moves (pendulum rates of 0.1-1 rad/s), so this is a real comparison.
    assert!(worst < 1e-12);
    // The truth recomputes the samples exactly.
    let again: Vec<_> = truth.gyro_samples().unwrap().collect();
    assert_eq!(again.len(), msgs.len());
    for (s, (_, imu)) in again.iter().zip(&msgs) {
        assert_eq!(s.stamp_ns, stamp_ns(imu));
        assert_eq!(
            s.raw,
            [
                imu.angular_velocity.x,
                imu.angular_velocity.y,
                imu.angular_velocity.z
            ]
        );
    }
    let peak = again
        .iter()
        .map(|s| s.rate_body.iter().fold(0.0f64, |a, v| a.max(v.abs())))
        .fold(0.0, f64::max);
    assert!(peak > 0.05, "{peak}");

    // The whole file is in log-time order (file order, not the index's).
    let bytes = std::fs::read(dir.path().join("g.mcap")).unwrap();
    let mut last = 0;
    let mut seen = 0;
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        assert!(m.log_time >= last, "{} after {last}", m.log_time);
        last = m.log_time;
        seen += 1;
    }
    assert!(seen > msgs.len());
}

#[test]
fn adding_a_gyro_leaves_the_images_byte_identical() {
    let dir = tempfile::tempdir().unwrap();
    let rig = Rig::paper_binned(8);
    let base = SimOptions {
        seed: 21,
        duration_s: 0.25,
        rate_hz: 40.0,
        // Compressing noisy images is most of the time in an unoptimised build.
        compression: Compression::None,
        ..SimOptions::default()
    };
    let with = SimOptions {
        gyro: Some(GyroOptions::preset_drawn(GyroGrade::Consumer, 21)),
        ..base
    };
    let a = run(&rig, &base, dir.path(), "plain");
    let b = run(&rig, &with, dir.path(), "gyro");
    assert!(a.gyro.is_none() && b.gyro.is_some());
    assert!(a.frames == b.frames && a.calibration_frames == b.calibration_frames);
    assert_eq!(a.motion, b.motion);
    let ra = Recording::open(dir.path().join("plain.mcap")).unwrap();
    let rb = Recording::open(dir.path().join("gyro.mcap")).unwrap();
    let topics: Vec<String> = rig
        .cameras
        .iter()
        .map(|c| c.topic.clone())
        .chain([rig.topics.marker.clone()])
        .collect();
    for topic in &topics {
        let read = |r: &Recording| -> Vec<(u64, u64, gyrocal_mcap::Bytes)> {
            r.messages(&MessageFilter::all().topic(topic.clone()))
                .unwrap()
                .map(|m| {
                    let m = m.unwrap();
                    (m.log_time, m.publish_time, m.data)
                })
                .collect()
        };
        let (ma, mb) = (read(&ra), read(&rb));
        assert!(!ma.is_empty());
        assert!(ma == mb, "{topic} differs");
    }
    let summary = rb.summary().unwrap();
    let t = summary.topic(&rig.topics.gyro).unwrap();
    assert_eq!(t.schema_name, "sensor_msgs/msg/Imu");
    assert_eq!(t.message_count, b.gyro.as_ref().unwrap().samples);
    // The noisy samples are recomputed from the truth exactly.
    let msgs = imu_messages(&dir.path().join("gyro.mcap"), &rig.topics.gyro);
    let again: Vec<_> = b.gyro_samples().unwrap().collect();
    assert_eq!(again.len(), msgs.len());
    for (s, (_, imu)) in again.iter().zip(&msgs) {
        let got = [
            imu.angular_velocity.x,
            imu.angular_velocity.y,
            imu.angular_velocity.z,
        ];
        assert_eq!(s.raw, got);
        assert!(s.raw != s.ideal, "noise and quantisation change the output");
    }
}

#[test]
fn white_noise_has_the_arw_per_sample_sigma() {
    let n = 1e-3;
    let gyro = GyroOptions {
        rate_hz: 400.0,
        arw_rad_sqrt_s: n,
        ..GyroOptions::default()
    };
    let samples = gyro_noise(&gyro, 5, 40_000);
    let expect = n / (1.0f64 / 400.0).sqrt();
    assert!((gyro.white_sigma() - expect).abs() < 1e-15);
    for i in 0..3 {
        let y: Vec<f64> = samples.iter().map(|s| s[i]).collect();
        let mean = y.iter().sum::<f64>() / y.len() as f64;
        let sd = (y.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (y.len() - 1) as f64).sqrt();
        eprintln!(
            "ARW axis {i}: sample sd / (N / sqrt(h)) = {:.4}",
            sd / expect
        );
        assert!(
            (sd / expect - 1.0).abs() < 0.02,
            "axis {i}: {sd} vs {expect}"
        );
        assert!(
            mean.abs() < 5.0 * expect / (y.len() as f64).sqrt(),
            "{mean}"
        );
        // White: the Allan deviation falls as N / sqrt(tau).
        for m in [1, 10, 100] {
            let tau = m as f64 / 400.0;
            let a = allan(&y, 1.0 / 400.0, m);
            assert!(
                (a / (n / tau.sqrt()) - 1.0).abs() < 0.1,
                "axis {i}, m {m}: {a}"
            );
        }
    }
    // Independent of the seed's stream elsewhere: another seed, other values.
    assert_ne!(gyro_noise(&gyro, 6, 3), samples[..3].to_vec());
    assert_eq!(gyro_noise(&gyro, 5, 3), samples[..3].to_vec());
}

#[test]
fn bias_instability_peaks_at_b_in_the_allan_curve() {
    // The constants are the peak of the closed form.
    let peak = (1..4000)
        .map(|i| gauss_markov_allan_deviation(1.0, 1.0, f64::from(i) * 1e-3))
        .fold(0.0, f64::max);
    assert!((peak - GM_ALLAN_PEAK).abs() < 1e-7, "{peak}");
    assert!(
        (gauss_markov_allan_deviation(1.0, 1.0, GM_ALLAN_PEAK_TAU) - GM_ALLAN_PEAK).abs() < 1e-15
    );
    // Small-tau series and closed form agree where they meet.
    let below = gauss_markov_allan_deviation(1.0, 1.0, 0.009_999_999);
    let above = gauss_markov_allan_deviation(1.0, 1.0, 0.010_000_001);
    assert!((below / above - 1.0).abs() < 1e-6, "{below} {above}");

    let (b, tau_c) = (1e-3, 1.0);
    let gyro = noise_only(0.0, b, tau_c, 0.0);
    assert!((gyro.gauss_markov_sigma() * GM_ALLAN_PEAK - b).abs() < 1e-18);
    let h = gyro.sample_interval_s();
    let series = gyro_noise(&gyro, 9, 400_000);
    // Peak: B.
    let m = (GM_ALLAN_PEAK_TAU * tau_c / h).round() as usize;
    let at_peak = allan3(&series, h, m);
    eprintln!("BI: Allan deviation at the peak / B = {:.4}", at_peak / b);
    assert!((at_peak / b - 1.0).abs() < 0.1, "{at_peak} vs {b}");
    // Either side of it, the closed form.
    for m in [10, 50, 2000] {
        let tau = m as f64 * h;
        let want = gauss_markov_allan_deviation(gyro.gauss_markov_sigma(), tau_c, tau);
        let got = allan3(&series, h, m);
        eprintln!("BI: tau {tau} s, Allan / closed form = {:.4}", got / want);
        assert!(
            (got / want - 1.0).abs() < 0.15,
            "tau {tau}: {got} vs {want}"
        );
    }
    // The process's own spread is the steady-state sigma.
    let var: f64 = series
        .iter()
        .flat_map(|s| s.iter())
        .map(|v| v * v)
        .sum::<f64>()
        / (3 * series.len()) as f64;
    assert!(
        (var.sqrt() / gyro.gauss_markov_sigma() - 1.0).abs() < 0.08,
        "{} vs {}",
        var.sqrt(),
        gyro.gauss_markov_sigma()
    );
}

#[test]
fn rate_random_walk_rises_as_k_sqrt_tau_over_3() {
    let k = 1e-4;
    let gyro = noise_only(0.0, 0.0, 1.0, k);
    let h = gyro.sample_interval_s();
    let series = gyro_noise(&gyro, 13, 400_000);
    for m in [100, 1000, 4000] {
        let tau = m as f64 * h;
        let want = k * (tau / 3.0).sqrt();
        let got = allan3(&series, h, m);
        eprintln!(
            "RRW: tau {tau} s, Allan / (K sqrt(tau / 3)) = {:.4}",
            got / want
        );
        assert!((got / want - 1.0).abs() < 0.2, "tau {tau}: {got} vs {want}");
    }
    // All three together: the model's curve, at a short and a long averaging time.
    let all = noise_only(2e-4, 1e-4, 2.0, 2e-5);
    let series = gyro_noise(&all, 17, 200_000);
    for m in [5, 400, 8000] {
        let tau = m as f64 * h;
        let (got, want) = (allan3(&series, h, m), all.allan_deviation(tau));
        eprintln!("all: tau {tau} s, Allan / model = {:.4}", got / want);
        assert!((got / want - 1.0).abs() < 0.2, "tau {tau}: {got} vs {want}");
    }
}

#[test]
fn quantisation_rounds_and_saturation_clamps_and_marks() {
    let q = GyroOptions {
        lsb: 0.01,
        range: 0.5,
        ..GyroOptions::default()
    };
    let close = |(v, s): (f64, bool), want: f64, sat: bool| (v - want).abs() < 1e-15 && s == sat;
    assert!(close(q.quantise(0.123), 0.12, false));
    assert!(close(q.quantise(-0.126), -0.13, false));
    assert!(close(q.quantise(0.4949), 0.49, false));
    assert!(close(q.quantise(0.4951), 0.5, true));
    assert!(close(q.quantise(7.0), 0.5, true));
    assert!(close(q.quantise(-7.0), -0.5, true));

    // In a recording: a 0.7 rad/s range clips the pendulum's faster swings.
    let dir = tempfile::tempdir().unwrap();
    let rig = Rig::paper_binned(8);
    let gyro = GyroOptions {
        range: 0.7,
        lsb: 1e-3,
        ..GyroOptions::preset(GyroGrade::Consumer).without_noise()
    };
    let opts = SimOptions {
        duration_s: 3.0,
        rate_hz: 10.0,
        ..quick(gyro, 0)
    };
    let truth = run(&rig, &opts, dir.path(), "sat");
    let msgs = imu_messages(&dir.path().join("sat.mcap"), &rig.topics.gyro);
    let samples: Vec<_> = truth.gyro_samples().unwrap().collect();
    assert_eq!(samples.len(), msgs.len());
    let mut clipped = [0u64; 3];
    for (s, (_, imu)) in samples.iter().zip(&msgs) {
        let got = [
            imu.angular_velocity.x,
            imu.angular_velocity.y,
            imu.angular_velocity.z,
        ];
        for i in 0..3 {
            let cov = imu.angular_velocity_covariance[4 * i];
            let step = (s.ideal[i] / 1e-3).round() * 1e-3;
            if step.abs() >= 0.7 {
                assert_eq!(got[i], 0.7f64.copysign(s.ideal[i]));
                assert!(cov.is_infinite() && s.saturated[i]);
                clipped[i] += 1;
            } else {
                assert_eq!(got[i], step);
                assert!(!s.saturated[i]);
                assert!((cov - 1e-6 / 12.0).abs() < 1e-18, "{cov}");
            }
        }
    }
    eprintln!(
        "saturation: {clipped:?} of {} samples clipped per axis",
        samples.len()
    );
    assert_eq!(clipped, truth.gyro.as_ref().unwrap().saturated);
    let top = samples
        .iter()
        .flat_map(|s| s.ideal)
        .fold(0.0f64, |a, v| a.max(v.abs()));
    assert!(clipped.iter().sum::<u64>() > 20, "{clipped:?} {top}");
    assert!(
        clipped.iter().sum::<u64>() < 3 * samples.len() as u64 / 2,
        "{clipped:?} of {}",
        samples.len()
    );
}

#[test]
fn options_are_validated_by_name() {
    let ok = GyroOptions::default();
    assert!(ok.validate().is_ok());
    for grade in [
        GyroGrade::Consumer,
        GyroGrade::Tactical,
        GyroGrade::Navigation,
    ] {
        GyroOptions::preset(grade).validate().unwrap();
        GyroOptions::preset_drawn(grade, 3).validate().unwrap();
    }
    let cases: Vec<(&str, GyroOptions)> = vec![
        ("gyro.rate_hz", GyroOptions { rate_hz: 0.0, ..ok }),
        (
            "gyro.rate_hz",
            GyroOptions {
                rate_hz: f64::NAN,
                ..ok
            },
        ),
        (
            "gyro.clock_offset_s",
            GyroOptions {
                clock_offset_s: f64::INFINITY,
                ..ok
            },
        ),
        (
            "gyro.start_delay_s",
            GyroOptions {
                start_delay_s: f64::NAN,
                ..ok
            },
        ),
        (
            "gyro.k",
            GyroOptions {
                k: [[1.0, 0.0, 0.0], [0.0, f64::NAN, 0.0], [0.0, 0.0, 1.0]],
                ..ok
            },
        ),
        (
            "gyro.k",
            GyroOptions {
                k: [[1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]],
                ..ok
            },
        ),
        (
            "gyro.bias",
            GyroOptions {
                bias: [0.0, 0.0, f64::INFINITY],
                ..ok
            },
        ),
        (
            "gyro.g_sensitivity",
            GyroOptions {
                g_sensitivity: [[f64::NAN; 3]; 3],
                ..ok
            },
        ),
        (
            "gyro.arw_rad_sqrt_s",
            GyroOptions {
                arw_rad_sqrt_s: -1.0,
                ..ok
            },
        ),
        (
            "gyro.bias_instability_rad_s",
            GyroOptions {
                bias_instability_rad_s: -1e-6,
                ..ok
            },
        ),
        (
            "gyro.bias_correlation_s",
            GyroOptions {
                bias_correlation_s: 0.0,
                ..ok
            },
        ),
        (
            "gyro.rrw_rad_s_sqrt_s",
            GyroOptions {
                rrw_rad_s_sqrt_s: f64::NAN,
                ..ok
            },
        ),
        ("gyro.lsb", GyroOptions { lsb: -0.1, ..ok }),
        ("gyro.lsb", GyroOptions { lsb: 50.0, ..ok }),
        ("gyro.range", GyroOptions { range: 0.0, ..ok }),
        (
            "gyro.gravity",
            GyroOptions {
                gravity: -9.8,
                ..ok
            },
        ),
    ];
    for (field, g) in cases {
        let e = g.validate().unwrap_err().to_string();
        assert!(e.contains(&format!("`{field}`")), "{field}: {e}");
        let sim = SimOptions {
            gyro: Some(g),
            ..SimOptions::default()
        };
        let e = sim.validate().unwrap_err().to_string();
        assert!(e.contains(&format!("`{field}`")), "{field}: {e}");
    }
    // A first sample before the clock's zero, or after the recording.
    let early = SimOptions {
        start_time_ns: 1_000_000_000,
        gyro: Some(GyroOptions {
            start_delay_s: -2.0,
            ..ok
        }),
        ..SimOptions::default()
    };
    assert!(
        early
            .validate()
            .unwrap_err()
            .to_string()
            .contains("`gyro.start_delay_s`")
    );
    let dir = tempfile::tempdir().unwrap();
    let late = quick(
        GyroOptions {
            start_delay_s: 1e3,
            ..ok
        },
        0,
    );
    let e = simulate(
        &Rig::paper_binned(8),
        &late,
        &dir.path().join("late.mcap"),
        &dir.path().join("late.json"),
        false,
        &mut |_| (),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("`gyro.start_delay_s`"), "{e}");
    // Unknown fields are refused, missing ones take the defaults.
    assert!(serde_json::from_str::<GyroOptions>(r#"{"rate": 100}"#).is_err());
    let parsed: GyroOptions = serde_json::from_str(r#"{"rate_hz": 100}"#).unwrap();
    assert_eq!(
        parsed,
        GyroOptions {
            rate_hz: 100.0,
            ..ok
        }
    );
}

#[test]
fn presets_have_their_grade_magnitudes_and_draws_differ_by_seed() {
    for grade in [
        GyroGrade::Consumer,
        GyroGrade::Tactical,
        GyroGrade::Navigation,
    ] {
        let m = grade.magnitudes();
        let fixed = GyroOptions::preset(grade);
        let a = GyroOptions::preset_drawn(grade, 1);
        assert_eq!(a, GyroOptions::preset_drawn(grade, 1));
        let b = GyroOptions::preset_drawn(grade, 2);
        assert_ne!(a.k, b.k);
        assert_ne!(a.bias, b.bias);
        for g in [fixed, a, b] {
            assert_eq!(g.arw_rad_sqrt_s, m.arw_rad_sqrt_s);
            assert_eq!(g.bias_instability_rad_s, m.bias_instability_rad_s);
            assert_eq!(g.rate_hz, 400.0);
            for i in 0..3 {
                assert!(g.bias[i].abs() <= 5.0 * m.bias_rad_s);
                for j in 0..3 {
                    let e = g.k[i][j] - f64::from(u8::from(i == j));
                    let size = if i == j { m.scale } else { m.misalignment_rad };
                    assert!(
                        e.abs() <= 5.0 * size,
                        "{grade:?} k[{i}][{j}] = {}",
                        g.k[i][j]
                    );
                    assert!(g.g_sensitivity[i][j].abs() <= 5.0 * m.g_sensitivity);
                }
            }
        }
        // The fixed preset's largest errors are the magnitudes.
        let scale = (0..3)
            .map(|i| (fixed.k[i][i] - 1.0).abs())
            .fold(0.0, f64::max);
        assert!((scale - m.scale).abs() < 1e-15);
    }
    // The typical values, in the units datasheets use.
    let deg_h = std::f64::consts::PI / 180.0 / 3600.0;
    let c = GyroGrade::Consumer.magnitudes();
    assert!((c.bias_instability_rad_s / deg_h - 10.0).abs() < 1e-9);
    let n = GyroGrade::Navigation.magnitudes();
    assert!((n.arw_rad_sqrt_s / (std::f64::consts::PI / 180.0 / 60.0) - 0.002).abs() < 1e-12);
}
