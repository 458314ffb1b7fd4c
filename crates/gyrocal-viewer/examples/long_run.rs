//! Writes the result of a long run without rendering its images, to measure the viewer on it:
//! an attitude result (`long.attitude.mcap` and `.csv`, written by gyrocal's own
//! `AttitudeWriter`), the gyro's stream (`long.mcap`, `sensor_msgs/msg/Imu` written by the
//! recording writer), the rig (`long.rig.toml`) and its cameras (`<camera>.json`).
//!
//! Each attitude frame is what the pipeline would give for the simulator's motion: the beams'
//! spots on the screens with Gaussian noise, the blobs the cameras would see (projected through
//! the true cameras), and the pose estimated from the noisy spots with gyrocal's estimator.
//! The gyro is the simulator's tactical-grade gyro over the same motion.
//!
//! ```sh
//! cargo run --release -p gyrocal-viewer --example long_run -- OUT_DIR [--duration-s 3600] \
//!     [--rate-hz 200] [--gyro-hz 1000]
//! ```

use gyrocal_core::association::{
    AssociatedFrame, Labelling, MAX_SCREEN_VIEWS, PixelSpot, SpotSource,
};
use gyrocal_core::attitude::{AttitudeOptions, SpotFrame, estimate_pose};
use gyrocal_io::files::camera_file::{CAMERA_FORMAT, CameraFile};
use gyrocal_io::files::rig::Rig;
use gyrocal_io::pipeline::FrameRecord;
use gyrocal_io::pipeline::output::AttitudeWriter;
use gyrocal_mcap::{Header, Imu, Quaternion, RecordingWriter, Time, Vector3, WriterOptions};
use gyrocal_output::write_atomic;
use gyrocal_sim::{GyroGrade, GyroOptions, Motion, MotionOptions, Term, gyro_samples, ideal_pixel};
use nalgebra::{Matrix2, Matrix3, Vector2};
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

struct Args {
    out: PathBuf,
    duration_s: f64,
    rate_hz: f64,
    gyro_hz: f64,
}

fn parse() -> Result<Args, String> {
    let mut it = std::env::args().skip(1);
    let mut out = None;
    let mut a = Args {
        out: PathBuf::new(),
        duration_s: 3600.0,
        rate_hz: 200.0,
        gyro_hz: 1000.0,
    };
    while let Some(arg) = it.next() {
        let mut num = |name: &str| -> Result<f64, String> {
            let v = it.next().ok_or_else(|| format!("{name} needs a value"))?;
            v.parse::<f64>()
                .ok()
                .filter(|x| x.is_finite() && *x > 0.0)
                .ok_or_else(|| format!("{name}: `{v}` is not a positive number"))
        };
        match arg.as_str() {
            "--duration-s" => a.duration_s = num("--duration-s")?,
            "--rate-hz" => a.rate_hz = num("--rate-hz")?,
            "--gyro-hz" => a.gyro_hz = num("--gyro-hz")?,
            s if s.starts_with("--") => return Err(format!("unknown option {s}")),
            s => out = Some(PathBuf::from(s)),
        }
    }
    a.out = out.ok_or("usage: long_run OUT_DIR [--duration-s S] [--rate-hz HZ] [--gyro-hz HZ]")?;
    Ok(a)
}

/// A smooth motion over the paper's ranges that repeats only after hours.
fn motion() -> Motion {
    let term = |amplitude: f64, frequency_hz: f64, phase_rad: f64| Term {
        amplitude,
        frequency_hz,
        phase_rad,
    };
    let deg = std::f64::consts::PI / 180.0;
    Motion {
        angles: [
            vec![term(30.0 * deg, 0.05, 0.3), term(10.0 * deg, 0.31, 1.0)],
            vec![term(15.0 * deg, 0.071, 2.0), term(8.0 * deg, 0.43, 0.5)],
            vec![term(20.0 * deg, 0.037, 1.2), term(10.0 * deg, 0.27, 2.2)],
        ],
        position: [
            vec![term(30.0, 0.013, 0.0)],
            vec![term(30.0, 0.017, 1.0)],
            vec![term(20.0, 0.011, 2.0)],
        ],
        centre_mm: MotionOptions::default().centre_mm,
    }
}

fn run(a: &Args) -> Result<(), String> {
    let started = Instant::now();
    std::fs::create_dir_all(&a.out).map_err(|e| format!("{}: {e}", a.out.display()))?;
    let rig = Rig::paper_binned(2);
    let mut rig_file = rig.clone();
    for c in &mut rig_file.cameras {
        c.model = None;
    }
    let err = |e: &dyn std::fmt::Display| e.to_string();
    write_atomic(
        &a.out.join("long.rig.toml"),
        rig_file.to_toml().as_bytes(),
        true,
    )
    .map_err(|e| err(&e))?;
    let cameras: Vec<_> = rig
        .cameras
        .iter()
        .map(|c| {
            c.model
                .ok_or_else(|| format!("the paper rig's camera {} has no model", c.id))
        })
        .collect::<Result<_, _>>()?;
    for (c, m) in rig.cameras.iter().zip(&cameras) {
        let file = CameraFile {
            format: CAMERA_FORMAT.into(),
            camera: *m,
            calibration: None,
        };
        write_atomic(
            &a.out.join(format!("{}.json", c.id)),
            file.to_json().as_bytes(),
            true,
        )
        .map_err(|e| err(&e))?;
    }
    let motion = motion();
    let separation = rig.beams.separation_mm.unwrap_or(20.0);
    let options = AttitudeOptions {
        geometry: rig.beams.geometry(),
        ..AttitudeOptions::default()
    };
    let start_ns: u64 = 1_000_000_000;
    let frames = (a.duration_s * a.rate_hz).round() as u64;
    let sigma_mm = 0.05;
    let noise = Normal::new(0.0, sigma_mm).map_err(|e| err(&e))?;
    let mut rng = rand::rngs::StdRng::seed_from_u64(7);
    let mcap = a.out.join("long.attitude.mcap");
    let csv = a.out.join("long.attitude.csv");
    let mut writer =
        AttitudeWriter::create(&mcap, &csv, &rig, &cameras, true).map_err(|e| err(&e))?;
    let mut posed = 0u64;
    for i in 0..frames {
        let stamp = start_ns + (i as f64 * 1e9 / a.rate_hz).round() as u64;
        let t = (stamp - start_ns) as f64 * 1e-9;
        let state = motion.state(t);
        let Some((spots, _)) = rig.beam_spots(&state.matrix, &state.origin, separation) else {
            continue;
        };
        let mut noisy = spots;
        for p in &mut noisy {
            // Noise in the screen's plane (x is the screens' normal).
            p.y += noise.sample(&mut rng);
            p.z += noise.sample(&mut rng);
        }
        let frame = SpotFrame::new(
            noisy,
            [Matrix3::from_diagonal(&nalgebra::Vector3::new(
                1e-6,
                sigma_mm * sigma_mm,
                sigma_mm * sigma_mm,
            )); 4],
        );
        let blobs: Vec<Vec<PixelSpot>> = rig
            .cameras
            .iter()
            .zip(&cameras)
            .map(|(c, m)| {
                c.watches
                    .spot_indices()
                    .iter()
                    .filter_map(|&s| ideal_pixel(m, &noisy[s]))
                    .map(|p: Vector2<f64>| PixelSpot {
                        pixel: p,
                        covariance: Matrix2::identity() * 1e-3,
                    })
                    .collect()
            })
            .collect();
        let result = estimate_pose(&frame, &options).map(|pose| AssociatedFrame {
            spots: frame,
            sources: [0u8, 1, 0, 1].map(|s| SpotSource {
                screen: s + 1,
                blobs: [Some(0); MAX_SCREEN_VIEWS],
                mono: false,
                chi2: 0.0,
                plane_distance_mm: 0.0,
            }),
            pose,
            rejected_join_chi2: f64::INFINITY,
            labelling: Labelling::Upright,
            stray_blobs: [0; 2],
        });
        let Ok(result) = result else { continue };
        posed += 1;
        writer
            .write(&FrameRecord {
                index: i,
                frame: i,
                stamp_ns: i128::from(stamp),
                log_time: stamp,
                blobs,
                result: Ok(result),
            })
            .map_err(|e| err(&e))?;
    }
    writer.finish().map_err(|e| err(&e))?;
    let att_s = started.elapsed().as_secs_f64();
    let gyro = GyroOptions {
        rate_hz: a.gyro_hz,
        ..GyroOptions::preset(GyroGrade::Tactical)
    };
    let end_ns = start_ns + (a.duration_s * 1e9) as u64;
    let rec_path = a.out.join("long.mcap");
    let mut rec = RecordingWriter::create(
        &rec_path,
        WriterOptions {
            force: true,
            ..WriterOptions::default()
        },
    )
    .map_err(|e| err(&e))?;
    let mut samples = 0u64;
    let mut no_estimate = [0.0; 9];
    no_estimate[0] = -1.0;
    for s in gyro_samples(&motion, start_ns, &gyro, 7, end_ns) {
        let imu = Imu {
            header: Header {
                stamp: Time::from_nanos(s.stamp_ns),
                frame_id: "gyro".into(),
            },
            orientation: Quaternion::default(),
            orientation_covariance: no_estimate,
            angular_velocity: Vector3 {
                x: s.raw[0],
                y: s.raw[1],
                z: s.raw[2],
            },
            angular_velocity_covariance: [0.0; 9],
            linear_acceleration: Vector3::default(),
            linear_acceleration_covariance: no_estimate,
        };
        rec.write_ros2(&rig.topics.gyro, s.stamp_ns, s.stamp_ns, &imu)
            .map_err(|e| err(&e))?;
        samples += 1;
    }
    rec.finish().map_err(|e| err(&e))?;
    println!(
        "{}: {posed} of {frames} frames posed ({:.0} s at {} Hz), attitude written in {att_s:.1} s; \
         {}: {samples} gyro samples at {} Hz; total {:.1} s",
        mcap.display(),
        a.duration_s,
        a.rate_hz,
        rec_path.display(),
        a.gyro_hz,
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

fn main() -> ExitCode {
    match parse().and_then(|a| run(&a)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
