//! The simulation itself ([`simulate`]): the calibration sequence, then the moving model's
//! spots, rendered frame after frame into every camera's image and written to an MCAP recording
//! with the lit markers and the gyro's samples in log-time order, and the truth JSON beside it.

use crate::geometry::{Blob, ideal_pixel, spot_blob};
use crate::gyro::{
    GM_ALLAN_PEAK_TAU, GYRO_FRAME_ID, GyroSample, GyroStream, gyro_noise_seed, gyro_samples,
};
use crate::motion::{Motion, arr};
use crate::options::{Compression, SimError, SimOptions};
use crate::render::{Pixels, frame_seed, render_camera_image, view_seed};
use crate::truth::{GyroTruth, MarkerFrameTruth, SpotFrameTruth, TRUTH_FORMAT, Truth, TruthCamera};
use gyrocal_core::camera::Camera;
use gyrocal_io::files::camera_file::{CAMERA_FORMAT, CameraFile};
use gyrocal_io::files::rig::{Rig, ScreenId};
use gyrocal_mcap::schemas::LitMarker;
use gyrocal_mcap::{
    ChunkCompression, Header, Image, Imu, Quaternion, RecordingWriter, Time, Vector3 as RosVector3,
    WriterOptions,
};
use gyrocal_output::write::{WriteError, write_atomic};
use nalgebra::{Matrix3, Vector3};
use rand::SeedableRng;
use rand::rngs::StdRng;
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Progress of a simulation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Progress {
    /// Frames written.
    pub frames_done: u64,
    /// Frames in all.
    pub frames_total: u64,
    /// Camera time of the last frame written, from the first frame (s).
    pub sim_time_s: f64,
}

/// Checks the options and the rig and returns the rig's true cameras (each camera must name a
/// calibration file: the simulation's truth).
pub fn checked_true_cameras(rig: &Rig, options: &SimOptions) -> Result<Vec<Camera>, SimError> {
    options.validate()?;
    rig.validate(Path::new("<rig>"))
        .map_err(|e| SimError::Rig(e.to_string()))?;
    rig.cameras
        .iter()
        .map(|c| {
            c.model.ok_or_else(|| {
                SimError::Rig(format!(
                    "camera `{}` has no true model (give it a calibration file)",
                    c.id
                ))
            })
        })
        .collect()
}

/// Simulates `rig` (each camera needs its true model, [`gyrocal_io::files::rig::RigCamera::model`]) and
/// writes the recording to `recording` and the truth JSON to `truth`, atomically; an existing
/// file is replaced only with `force`. `progress` is called after every frame. Returns the
/// truth.
pub fn simulate(
    rig: &Rig,
    options: &SimOptions,
    recording: &Path,
    truth: &Path,
    force: bool,
    progress: &mut dyn FnMut(&Progress),
) -> Result<Truth, SimError> {
    let cameras = checked_true_cameras(rig, options)?;
    for p in [recording, truth] {
        if !force && p.exists() {
            return Err(WriteError::Exists { path: p.to_owned() }.into());
        }
    }
    if recording == truth {
        return Err(SimError::Rig(
            "the recording and the truth file must differ".into(),
        ));
    }
    let separation = options
        .separation_mm
        .or(rig.beams.separation_mm)
        .unwrap_or(0.0);
    let motion = Motion::random(&options.motion, &mut StdRng::seed_from_u64(options.seed));
    let markers = rig.all_markers();
    let n_cal = markers.len() as u64 * u64::from(options.frames_per_marker);
    let n_spot = (options.duration_s * options.rate_hz).round() as u64;
    // `validate` bounds the spot frames; the calibration sequence's length also depends on
    // the rig's markers, so it is bounded here, before any file is created.
    if n_cal.saturating_add(n_spot) > 100_000_000 {
        return Err(SimError::Options {
            field: "frames_per_marker".into(),
            problem: format!(
                "{} frames per marker for {} markers, with {n_spot} spot frames, make more than \
                 1e8 frames",
                options.frames_per_marker,
                markers.len()
            ),
        });
    }
    let total = n_cal + n_spot;
    let stamp = |k: u64| options.start_time_ns + (k as f64 * 1e9 / options.rate_hz).round() as u64;
    let mut writer = RecordingWriter::create(
        recording,
        WriterOptions {
            compression: match options.compression {
                Compression::Zstd => Some(ChunkCompression::Zstd),
                Compression::Lz4 => Some(ChunkCompression::Lz4),
                Compression::None => None,
            },
            force,
            // Images, IMU and lit markers, all ROS 2 messages in CDR.
            profile: gyrocal_mcap::ROS2_PROFILE.into(),
            ..WriterOptions::default()
        },
    )?;
    // The gyro covers the recording: stamps (its clock) from its first sample up to the end of
    // the last frame period (camera clock), interleaved with the frames in log-time order.
    let end_ns = stamp(total);
    let mut gyro = match &options.gyro {
        Some(g) => {
            let first = g.stamp_ns(options.start_time_ns, 0);
            if first >= end_ns {
                return Err(SimError::Options {
                    field: "gyro.start_delay_s".into(),
                    problem: format!(
                        "the first gyro sample ({first} ns) is after the recording's end ({end_ns} ns)"
                    ),
                });
            }
            if g.sample_count(options.start_time_ns, end_ns) > 1_000_000_000 {
                return Err(SimError::Options {
                    field: "gyro.rate_hz".into(),
                    problem: "more than 1e9 gyro samples".into(),
                });
            }
            Some(GyroWriter {
                stream: gyro_samples(&motion, options.start_time_ns, g, options.seed, end_ns)
                    .peekable(),
                topic: &rig.topics.gyro,
                variance: g.white_sigma().powi(2) + g.lsb * g.lsb / 12.0,
                saturated: [0; 3],
                written: 0,
            })
        }
        None => None,
    };
    let mut cal_truth = Vec::new();
    let mut spot_truth = Vec::new();
    let axes = [rig.screen1.axes(), rig.screen2.axes()];
    for k in 0..total {
        let ns = stamp(k);
        if let Some(g) = &mut gyro {
            g.write_until(&mut writer, Some(ns))?;
        }
        let t = (ns - options.start_time_ns) as f64 * 1e-9;
        // The blobs every camera may see, and the truth.
        let mut per_camera: Vec<Vec<Blob>> = vec![Vec::new(); cameras.len()];
        let mut lit = None;
        if k < n_cal {
            let m = markers[(k / u64::from(options.frames_per_marker)) as usize];
            let s = options.marker_sigma_mm;
            let blob = Blob {
                centre_mm: Vector3::from(m.world_mm),
                covariance_mm2: Matrix3::identity() * (s * s),
                electrons: options.marker_electrons,
            };
            let mut pixels = BTreeMap::new();
            for (i, cam) in cameras.iter().enumerate() {
                per_camera[i].push(blob);
                if let Some(p) = ideal_pixel(cam, &blob.centre_mm) {
                    pixels.insert(rig.cameras[i].id.clone(), [p.x, p.y]);
                }
            }
            lit = Some(m.id);
            cal_truth.push(MarkerFrameTruth {
                frame: k,
                stamp_ns: ns,
                marker_id: m.id,
                marker_mm: m.world_mm,
                pixels,
            });
        } else {
            let state = motion.state(t);
            let (spots, inside) = rig
                .beam_spots(&state.matrix, &state.origin, separation)
                .ok_or_else(|| {
                    SimError::Rig(format!("a beam is parallel to the screens at t = {t} s"))
                })?;
            let mut pixels = BTreeMap::new();
            for (i, (cam, rc)) in cameras.iter().zip(&rig.cameras).enumerate() {
                let mut px = [None; 4];
                let ax = axes[usize::from(rc.watches == ScreenId::Screen2)];
                for s in rc.watches.spot_indices() {
                    if inside[s] {
                        per_camera[i].push(spot_blob(options, &spots, s, ax));
                        px[s] = ideal_pixel(cam, &spots[s]).map(|p| [p.x, p.y]);
                    }
                }
                pixels.insert(rc.id.clone(), px);
            }
            spot_truth.push(SpotFrameTruth {
                frame: k,
                stamp_ns: ns,
                t_s: t,
                angles_rad: state.angles,
                rate_body_rad_s: arr(&state.rate_body),
                position_mm: arr(&state.origin),
                spots_mm: spots.map(|s| arr(&s)),
                on_screen: inside,
                pixels,
            });
        }
        // Render the cameras in parallel; each image has its own noise stream, and the images
        // are collected in camera order, so the recording does not depend on the threads.
        // The markers are lamps: incoherent light, no speckle. Their lens ghosts are not
        // rendered (the calibration sequence is left as it was measured).
        let frame_options = if k < n_cal {
            SimOptions {
                speckle_contrast: 0.0,
                speckle_f_number: None,
                ghost_fraction: 0.0,
                ..*options
            }
        } else {
            *options
        };
        let images: Vec<Pixels> = cameras
            .par_iter()
            .zip(&per_camera)
            .enumerate()
            .map(|(i, (cam, blobs))| {
                render_camera_image(
                    cam,
                    blobs,
                    &frame_options,
                    view_seed(options.seed, i),
                    &mut StdRng::seed_from_u64(frame_seed(options.seed, k, i)),
                )
            })
            .collect();
        for ((rc, cam), pixels) in rig.cameras.iter().zip(&cameras).zip(images) {
            let header = Header {
                stamp: Time::from_nanos(ns),
                frame_id: rc.id.clone(),
            };
            let (w, h) = (cam.sensor.width, cam.sensor.height);
            let img = match pixels {
                Pixels::U8(p) => Image::mono8(header, w, h, p)?,
                Pixels::U16(p) => Image::mono16(header, w, h, &p)?,
            };
            writer.write_ros2(&rc.topic, ns, ns, &img)?;
        }
        if let Some(id) = lit {
            writer.write_ros2(
                &rig.topics.marker,
                ns,
                ns,
                &LitMarker {
                    stamp_ns: ns,
                    marker_id: id,
                },
            )?;
        }
        progress(&Progress {
            frames_done: k + 1,
            frames_total: total,
            sim_time_s: t,
        });
        // Stop between frames; the recording's temporary file goes with the writer.
        gyrocal_output::interrupt::check()?;
    }
    if let Some(g) = &mut gyro {
        g.write_until(&mut writer, None)?;
    }
    let gyro_truth = options.gyro.as_ref().zip(gyro).map(|(g, w)| GyroTruth {
        topic: rig.topics.gyro.clone(),
        frame_id: GYRO_FRAME_ID.into(),
        options: *g,
        noise_seed: gyro_noise_seed(options.seed),
        samples: w.written,
        first_stamp_ns: g.stamp_ns(options.start_time_ns, 0),
        end_ns,
        arw_rad_sqrt_s: g.arw_rad_sqrt_s,
        white_sigma_rad_s: g.white_sigma(),
        bias_instability_rad_s: g.bias_instability_rad_s,
        bias_correlation_s: g.bias_correlation_s,
        gauss_markov_sigma_rad_s: g.gauss_markov_sigma(),
        bias_instability_tau_s: GM_ALLAN_PEAK_TAU * g.bias_correlation_s,
        rrw_rad_s_sqrt_s: g.rrw_rad_s_sqrt_s,
        saturated: w.saturated,
    });
    let written: PathBuf = writer.finish()?;
    // The true cameras are listed separately; the rig carries none (as its JSON would).
    let mut truth_rig = rig.resolved();
    for c in &mut truth_rig.cameras {
        c.model = None;
    }
    let truth_value = Truth {
        format: TRUTH_FORMAT.into(),
        seed: options.seed,
        options: *options,
        rig: truth_rig,
        cameras: rig
            .cameras
            .iter()
            .zip(&cameras)
            .map(|(rc, cam)| TruthCamera {
                id: rc.id.clone(),
                topic: rc.topic.clone(),
                watches: rc.watches,
                camera: CameraFile {
                    format: CAMERA_FORMAT.into(),
                    camera: *cam,
                    calibration: None,
                },
            })
            .collect(),
        separation_mm: separation,
        motion,
        recording: written
            .file_name()
            .map(|f| f.to_string_lossy().into_owned())
            .unwrap_or_default(),
        calibration_frames: cal_truth,
        frames: spot_truth,
        gyro: gyro_truth,
    };
    let json = serde_json::to_vec_pretty(&truth_value).expect("truth serialises");
    write_atomic(truth, &json, force)?;
    Ok(truth_value)
}

/// The `sensor_msgs/msg/Imu` message of a sample: `angular_velocity` the output, its
/// covariance diagonal `variance` (`+inf` on a saturated axis); no orientation and no
/// acceleration (covariance element 0 = -1, REP 145).
fn imu_message(s: &GyroSample, variance: f64) -> Imu {
    let mut no_estimate = [0.0; 9];
    no_estimate[0] = -1.0;
    let mut cov = [0.0; 9];
    for i in 0..3 {
        cov[4 * i] = if s.saturated[i] {
            f64::INFINITY
        } else {
            variance
        };
    }
    Imu {
        header: Header {
            stamp: Time::from_nanos(s.stamp_ns),
            frame_id: GYRO_FRAME_ID.into(),
        },
        orientation: Quaternion::default(),
        orientation_covariance: no_estimate,
        angular_velocity: RosVector3 {
            x: s.raw[0],
            y: s.raw[1],
            z: s.raw[2],
        },
        angular_velocity_covariance: cov,
        linear_acceleration: RosVector3::default(),
        linear_acceleration_covariance: no_estimate,
    }
}

/// The gyro's output while a simulation writes it.
struct GyroWriter<'a> {
    stream: std::iter::Peekable<GyroStream<'a>>,
    topic: &'a str,
    variance: f64,
    saturated: [u64; 3],
    written: u64,
}

impl GyroWriter<'_> {
    /// Writes the samples stamped up to `until_ns` (all that are left: `None`).
    fn write_until(
        &mut self,
        writer: &mut RecordingWriter,
        until_ns: Option<u64>,
    ) -> Result<(), SimError> {
        while let Some(s) = self
            .stream
            .next_if(|s| until_ns.is_none_or(|u| s.stamp_ns <= u))
        {
            writer.write_ros2(
                self.topic,
                s.stamp_ns,
                s.stamp_ns,
                &imu_message(&s, self.variance),
            )?;
            for (n, &sat) in self.saturated.iter_mut().zip(&s.saturated) {
                *n += u64::from(sat);
            }
            self.written += 1;
        }
        Ok(())
    }
}
