//! The rendered pipeline on spots with real-world effects (speckle, footprints, background
//! ramps, saturation): a simulated recording of the binned paper rig, its attitude from the
//! images with the true cameras, and how it compares with the truth. Shared by the speckle
//! tests and the `spot_effects` study (`docs/pipeline.md`, "Speckle").

use crate::pipeline::GyroRun;
use gyrocal_core::attitude::euler_to_matrix;
use gyrocal_core::camera::Camera;
use gyrocal_core::rotation::log_so3;
use gyrocal_io::files::rig::Rig;
use gyrocal_io::gyro::{attitude_sample, read_gyro};
use gyrocal_io::pipeline::noise_survey::{CameraNoise, CameraSpeckle, ScreenStereo};
use gyrocal_io::pipeline::{FrameError, FrameRecord, PipelineOptions, process_recording};
use gyrocal_sim::spot_level::gyro_truth;
use gyrocal_sim::{Compression, GyroOptions, SimOptions, SpotFrameTruth, Truth, simulate};
use nalgebra::Vector3;
use std::collections::BTreeMap;
use std::path::Path;

/// What to render, beyond the simulator's defaults.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpotEffects {
    /// Binning of the paper rig's cameras.
    pub bin: u32,
    /// Frames of the spot sequence (at 50 Hz).
    pub frames: usize,
    /// Seed.
    pub seed: u64,
    /// Speckle contrast (0: smooth spots).
    pub speckle_contrast: f64,
    /// Speckle grain (px).
    pub speckle_grain_px: f64,
    /// The speckle from the lens' f-number instead (`SimOptions::speckle_f_number`).
    pub speckle_f_number: Option<f64>,
    /// A new speckle pattern every frame instead of one fixed to the screen.
    pub speckle_per_frame: bool,
    /// Background ramp across each image (DN).
    pub background_ramp_dn: f64,
    /// A lit room's light (DN; `SimOptions::room_light_dn`).
    pub room_light_dn: f64,
    /// Each spot's lens ghost, this fraction of its light (`SimOptions::ghost_fraction`).
    pub ghost_fraction: f64,
    /// A CCD's blooming (`SimOptions::blooming`).
    pub blooming: bool,
    /// A spot's size on the screen (mm; `None`: the simulator's default).
    pub spot_sigma_mm: Option<f64>,
    /// Spots as the beams' oblique footprints.
    pub beam_footprint: bool,
    /// The rig file gives the cameras' gain.
    pub gain_given: bool,
    /// A spot's signal (electrons; `None`: the simulator's default).
    pub spot_electrons: Option<f64>,
    /// The recording has the calibration sequence (one frame per marker) before the spots.
    pub markers: bool,
    /// The pipeline pools each camera's speckle (`PipelineOptions::pool_speckle`); `false`:
    /// each spot measures its own.
    pub pool_speckle: bool,
    /// The pipeline scales each screen's centroid covariances to its stereo scatter
    /// (`PipelineOptions::stereo_scale`).
    pub stereo_scale: bool,
}

impl Default for SpotEffects {
    fn default() -> Self {
        SpotEffects {
            bin: 2,
            frames: 80,
            seed: 18,
            speckle_contrast: 0.0,
            speckle_grain_px: 1.0,
            speckle_f_number: None,
            speckle_per_frame: false,
            background_ramp_dn: 0.0,
            room_light_dn: 0.0,
            ghost_fraction: 0.0,
            blooming: false,
            spot_sigma_mm: None,
            beam_footprint: false,
            gain_given: true,
            spot_electrons: None,
            markers: true,
            pool_speckle: true,
            stereo_scale: true,
        }
    }
}

/// The attitude of a rendered recording against its truth.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderedAttitude {
    /// Frames of the recording.
    pub frames: usize,
    /// Frames with all four spots on their screens and seen by a camera.
    pub seen: usize,
    /// Of those, the frames posed.
    pub posed: usize,
    /// Mean rotation NSE of the posed frames (3 expected).
    pub nse: f64,
    /// RMS attitude error per axis (yaw, pitch, roll; arcsec) of the posed frames.
    pub rms_error_arcsec: [f64; 3],
    /// RMS reported standard deviation per axis (arcsec).
    pub rms_std_arcsec: [f64; 3],
    /// Why the frames with every spot seen were not posed: count per reason (the error's
    /// message up to its first number, so that like failures group).
    pub failures: BTreeMap<String, usize>,
    /// The first such failure in full.
    pub first_failure: Option<String>,
    /// The noise survey of the cameras without a gain (empty with the gain given).
    pub noise: Vec<CameraNoise>,
    /// The speckle survey (empty when not pooled).
    pub speckle: Vec<CameraSpeckle>,
    /// The stereo survey (empty when not asked).
    pub stereo: Vec<ScreenStereo>,
    /// Per camera (rig order): its id, the mean of `e^T C^-1 e` over its blobs matched to a
    /// true spot within 3 px (`e` the centroid's error, `C` its reported covariance; 2 when
    /// honest), and how many.
    pub centroid_nse: Vec<(String, f64, usize)>,
    /// Posed frames with blobs set aside as stray light, and those blobs.
    pub stray_frames: u64,
    /// The blobs set aside.
    pub stray_blobs: u64,
}

impl RenderedAttitude {
    /// Fraction of the frames with every spot seen that were posed.
    pub fn posed_fraction(&self) -> f64 {
        self.posed as f64 / self.seen.max(1) as f64
    }
}

/// The simulator's options for `e`.
pub fn sim_options(e: &SpotEffects) -> SimOptions {
    let d = SimOptions::default();
    SimOptions {
        seed: e.seed,
        duration_s: e.frames as f64 / 50.0,
        rate_hz: 50.0,
        frames_per_marker: u32::from(e.markers),
        speckle_contrast: e.speckle_contrast,
        speckle_grain_px: e.speckle_grain_px,
        speckle_f_number: e.speckle_f_number,
        speckle_per_frame: e.speckle_per_frame,
        background_ramp_dn: e.background_ramp_dn,
        room_light_dn: e.room_light_dn,
        ghost_fraction: e.ghost_fraction,
        blooming: e.blooming,
        spot_sigma_mm: e.spot_sigma_mm.unwrap_or(d.spot_sigma_mm),
        beam_footprint: e.beam_footprint,
        spot_electrons: e.spot_electrons.unwrap_or(d.spot_electrons),
        ..d
    }
}

/// A failure's group: its message with every number written `#`, cut at 90 characters.
fn failure_group(e: &FrameError) -> String {
    let mut out = String::new();
    let mut in_number = false;
    for ch in e.to_string().chars() {
        let digit = ch.is_ascii_digit() || (in_number && matches!(ch, '.' | 'e' | '-'));
        if digit && !in_number {
            out.push('#');
        } else if !digit {
            out.push(ch);
        }
        in_number = digit;
    }
    out.chars().take(90).collect()
}

/// A rendered recording of `options` on the paper rig binned `e.bin` times, measured by the
/// image pipeline with the true cameras (and, with `e.gain_given`, the true gain): the rig, the
/// truth and one record per frame, and the pipeline's noise survey.
struct Measured {
    rig: Rig,
    truth: Truth,
    records: Vec<FrameRecord>,
    noise: Vec<CameraNoise>,
    speckle: Vec<CameraSpeckle>,
    stereo: Vec<ScreenStereo>,
    stray: (u64, u64),
}

fn render_and_measure(e: &SpotEffects, options: &SimOptions, dir: &Path) -> Measured {
    let mut rig = Rig::paper_binned(e.bin);
    let rec = dir.join("effects.mcap");
    let truth = simulate(
        &rig,
        options,
        &rec,
        &dir.join("effects.truth.json"),
        false,
        &mut |_| {},
    )
    .expect("the simulation");
    if e.gain_given {
        for c in &mut rig.cameras {
            c.gain_e_per_dn = Some(options.sensor_model().gain_e_per_dn);
        }
    }
    for c in &mut rig.cameras {
        c.blooming = options.blooming;
    }
    let cams: Vec<Camera> = rig
        .cameras
        .iter()
        .map(|c| c.model.expect("the paper rig's true cameras"))
        .collect();
    let mut records = Vec::new();
    let summary = process_recording(
        &rig,
        &cams,
        &rec,
        &PipelineOptions {
            pool_speckle: e.pool_speckle,
            stereo_scale: e.stereo_scale,
            ..PipelineOptions::for_rig(&rig)
        },
        &mut |r| {
            records.push(r.clone());
            Ok(())
        },
        &mut |_| {},
    )
    .expect("the pipeline");
    assert_eq!(records.len(), truth.frames.len(), "one record per frame");
    Measured {
        rig,
        truth,
        records,
        noise: summary.noise,
        speckle: summary.speckle,
        stereo: summary.stereo,
        stray: (summary.stray_frames, summary.stray_blobs),
    }
}

/// Per camera: the mean normalised squared error of its blobs against the true spots' pixels
/// (see [`RenderedAttitude::centroid_nse`]).
fn centroid_nse(rig: &Rig, records: &[FrameRecord], truth: &Truth) -> Vec<(String, f64, usize)> {
    rig.cameras
        .iter()
        .enumerate()
        .map(|(c, cam)| {
            let (mut sum, mut n) = (0.0, 0usize);
            for (r, t) in records.iter().zip(&truth.frames) {
                let (Some(blobs), Some(px)) = (r.blobs.get(c), t.pixels.get(&cam.id)) else {
                    continue;
                };
                for p in px.iter().flatten() {
                    let nearest = blobs.iter().min_by(|a, b| {
                        let d = |s: &gyrocal_core::association::PixelSpot| {
                            (s.pixel.x - p[0]).powi(2) + (s.pixel.y - p[1]).powi(2)
                        };
                        d(a).total_cmp(&d(b))
                    });
                    let Some(b) = nearest else { continue };
                    let e = nalgebra::Vector2::new(b.pixel.x - p[0], b.pixel.y - p[1]);
                    if e.norm() > 3.0 {
                        continue;
                    }
                    if let Some(inv) = b.covariance.try_inverse() {
                        sum += e.dot(&(inv * e));
                        n += 1;
                    }
                }
            }
            (cam.id.clone(), sum / n.max(1) as f64, n)
        })
        .collect()
}

/// Whether every spot of a frame is on its screen and seen by a camera.
fn all_seen(t: &SpotFrameTruth) -> bool {
    (0..4).all(|s| t.on_screen[s] && t.pixels.values().any(|px| px[s].is_some()))
}

/// Renders `e` into a temporary directory and measures the attitude from its images.
pub fn rendered_attitude(e: &SpotEffects) -> RenderedAttitude {
    let dir = tempfile::tempdir().expect("a temporary directory");
    let Measured {
        rig,
        truth,
        records,
        noise,
        speckle,
        stereo,
        stray,
    } = render_and_measure(e, &sim_options(e), dir.path());
    let mut out = RenderedAttitude {
        frames: records.len(),
        seen: 0,
        posed: 0,
        nse: 0.0,
        rms_error_arcsec: [0.0; 3],
        rms_std_arcsec: [0.0; 3],
        failures: BTreeMap::new(),
        first_failure: None,
        noise,
        speckle,
        stereo,
        centroid_nse: Vec::new(),
        stray_frames: stray.0,
        stray_blobs: stray.1,
    };
    out.centroid_nse = centroid_nse(&rig, &records, &truth);
    let arcsec = 180.0 / std::f64::consts::PI * 3600.0;
    let mut n = 0usize;
    for (r, t) in records.iter().zip(&truth.frames) {
        let all_seen = all_seen(t);
        out.seen += usize::from(all_seen);
        let a = match &r.result {
            Ok(a) => a,
            Err(err) => {
                if all_seen {
                    *out.failures.entry(failure_group(err)).or_default() += 1;
                    out.first_failure
                        .get_or_insert_with(|| format!("frame {}: {err}", r.index));
                }
                continue;
            }
        };
        out.posed += usize::from(all_seen);
        let [y, p, q] = t.angles_rad;
        let c = a.pose.attitude.rotation_covariance;
        let e = log_so3(&(a.pose.attitude.matrix.transpose() * euler_to_matrix(y, p, q)));
        out.nse += e.dot(&(c.try_inverse().expect("a covariance") * e));
        let at = &a.pose.attitude;
        let err = [at.yaw - y, at.pitch - p, at.roll - q];
        // Near gimbal lock the Euler covariance is undefined: the rotation's then.
        let cov = at.euler_covariance.unwrap_or(c);
        for k in 0..3 {
            out.rms_error_arcsec[k] += (err[k] * arcsec).powi(2);
            out.rms_std_arcsec[k] += cov[(k, k)] * arcsec * arcsec;
        }
        n += 1;
    }
    let n = n.max(1) as f64;
    out.nse /= n;
    for k in 0..3 {
        out.rms_error_arcsec[k] = (out.rms_error_arcsec[k] / n).sqrt();
        out.rms_std_arcsec[k] = (out.rms_std_arcsec[k] / n).sqrt();
    }
    out
}

/// A gyro calibration run on rendered images: `seconds` of `e`'s spots at 50 Hz (its `frames`
/// and `seed` replaced) with `gyro` in the model, uncompressed, measured by the image pipeline;
/// the gyro read back from the recording as `gyrocal run` reads it. The truth is the gyro's
/// error model with its bias the constant one plus the drift's mean over the posed frames.
pub fn rendered_gyro_run(e: &SpotEffects, seed: u64, seconds: f64, gyro: GyroOptions) -> GyroRun {
    let e = SpotEffects {
        frames: (seconds * 50.0).round() as usize,
        seed,
        ..*e
    };
    let options = SimOptions {
        gyro: Some(gyro),
        compression: Compression::None,
        ..sim_options(&e)
    };
    let dir = tempfile::tempdir().expect("a temporary directory");
    let Measured {
        rig,
        truth,
        records,
        ..
    } = render_and_measure(&e, &options, dir.path());
    let t0 = records
        .iter()
        .find(|r| r.result.is_ok())
        .expect("a posed frame")
        .stamp_ns;
    let mut run = GyroRun {
        attitude: Vec::new(),
        true_attitude: Vec::new(),
        gyro: Vec::new(),
        truth: gyro_truth(&gyro),
        frames: records.len(),
        without_pose: 0,
        lost: 0,
    };
    for (r, t) in records.iter().zip(&truth.frames) {
        match attitude_sample(r, t0) {
            Some(a) => {
                run.attitude.push(a);
                let [y, p, q] = t.angles_rad;
                run.true_attitude.push(euler_to_matrix(y, p, q));
            }
            None => {
                run.without_pose += 1;
                run.lost += usize::from(all_seen(t));
            }
        }
    }
    let (samples, _) = read_gyro(
        &dir.path().join("effects.mcap"),
        &rig.topics.gyro,
        t0,
        Some(gyro.range),
    )
    .expect("the gyro's samples");
    run.gyro = samples;
    let span = match (run.attitude.first(), run.attitude.last()) {
        (Some(a), Some(b)) => (a.t_s, b.t_s),
        _ => (0.0, 0.0),
    };
    let epoch = u64::try_from(t0).expect("a stamp after 1970");
    let drift = truth
        .gyro_samples()
        .expect("the simulated gyro")
        .mean_drift(epoch, span);
    run.truth.bias += Vector3::from(drift);
    run
}
