//! `gyrocal demo`: the whole job on a simulated recording of the paper's rig, against the truth.
//!
//! Simulates the rig (marker calibration sequence, then the moving model's spots rendered into
//! ROS 2 images), calibrates the four cameras from the recording's marker sequence, computes the
//! attitude trajectory from the images with the calibrated cameras, and compares every
//! estimate with the truth by its normalised squared error.

use anyhow::{Context, Result, bail};
use gyrocal_core::gyro::GyroModel;
use gyrocal_io::budget::{FrameBlobs, with_budget_of};
use gyrocal_io::files::rig::Rig;
use gyrocal_io::gyro::{attitude_sample, check_gyro, check_gyro_with, read_gyro};
use gyrocal_io::pipeline::markers::calibrate_cameras;
use gyrocal_io::pipeline::output::AttitudeWriter;
use gyrocal_io::pipeline::{PipelineOptions, PipelineSummary, process_recording};
use gyrocal_output::write_atomic;
use gyrocal_sim::evaluate::{AttitudeCheck, CameraCheck, all_visible, check_camera};
use gyrocal_sim::{GyroGrade, GyroOptions, SimOptions, simulate};
use indicatif::{ProgressBar, ProgressStyle};
use nalgebra::{Matrix3, Vector3};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Options of `demo`.
#[derive(Debug, clap::Args)]
#[command(mut_arg("force", |a| a.help("Replace existing files in the --keep directory")))]
#[command(mut_arg("json", |a| a.help("Print machine-readable JSON")))]
#[command(mut_arg("quiet", |a| a.help("No progress bars")))]
pub struct Args {
    /// Seed of the simulation (motion and noise).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Length of the spot sequence (s).
    #[arg(long, default_value_t = 8.0)]
    pub duration_s: f64,
    /// Camera frame rate (Hz).
    #[arg(long, default_value_t = 100.0)]
    pub rate_hz: f64,
    /// Bin the cameras' pixels N x N (1: the paper's 1280 x 1024 cameras; slower).
    #[arg(long, default_value_t = 2)]
    pub bin: u32,
    /// Keep the files (recording, truth, rig, cameras, attitude) in this directory; default a
    /// temporary directory removed at the end.
    #[arg(long)]
    pub keep: Option<PathBuf>,
    /// Keep the files in this directory (as --keep) with the run's gyro report (gyro.json), its
    /// plots and the calibration certificate of the simulated unit (certificate.html).
    #[arg(long, value_name = "DIR", conflicts_with = "keep")]
    pub certificate: Option<PathBuf>,
    #[command(flatten)]
    pub certificate_args: crate::certificate::CertificateArgs,
    /// Calibrate each camera from its own markers only, without the rig's self-calibration.
    #[arg(long)]
    pub no_self_calibration: bool,
    #[command(flatten)]
    pub model: crate::calibrate_gyro::GyroModelArgs,
    #[command(flatten)]
    pub replace: crate::flags::Force,
    #[command(flatten)]
    pub print: crate::flags::Json,
    #[command(flatten)]
    pub progress: crate::flags::Quiet,
}

fn bar(quiet: bool, len: u64, what: &str) -> ProgressBar {
    let b = if quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(len)
    };
    b.set_style(
        ProgressStyle::with_template(&format!(
            "{what:<10} {{bar:40}} {{percent:>3}}% ({{elapsed_precise}}, eta {{eta}})"
        ))
        .expect("a valid template"),
    );
    b
}

/// One camera's result.
#[derive(Debug, serde::Serialize)]
struct CameraResult {
    id: String,
    markers: usize,
    rms_px: f64,
    check: Option<CameraCheck>,
}

pub fn run(args: &Args) -> Result<()> {
    if !(1..=8).contains(&args.bin) {
        bail!("--bin must be 1 to 8");
    }
    let fit_options = args.model.fit_options()?;
    let temp;
    let keep = args.keep.as_ref().or(args.certificate.as_ref());
    if let Some(d) = &args.certificate {
        let html = d.join(crate::certificate::CERTIFICATE_HTML);
        args.certificate_args
            .check_before(&html, args.replace.force)?;
        gyrocal_plot::check_plot_paths(d, args.replace.force)?;
    }
    let dir: &Path = match keep {
        Some(d) => {
            std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
            d
        }
        None => {
            temp = tempfile::tempdir().context("creating a temporary directory")?;
            temp.path()
        }
    };
    let started = Instant::now();
    let options = SimOptions {
        seed: args.seed,
        duration_s: args.duration_s,
        rate_hz: args.rate_hz,
        gyro: Some(GyroOptions::preset(GyroGrade::Tactical)),
        ..SimOptions::default()
    };
    let mut rig = Rig::paper_binned(args.bin);
    for c in &mut rig.cameras {
        c.gain_e_per_dn = Some(options.sensor_model().gain_e_per_dn);
    }
    let recording = dir.join("demo.mcap");
    let truth_path = dir.join("demo.truth.json");
    // 1. Simulate.
    let sim_bar = bar(args.progress.quiet || args.print.json, 1, "simulate");
    let truth = simulate(
        &rig,
        &options,
        &recording,
        &truth_path,
        args.replace.force,
        &mut |p| {
            sim_bar.set_length(p.frames_total);
            sim_bar.set_position(p.frames_done);
        },
    )
    .with_context(|| format!("simulating into {}", recording.display()))?;
    sim_bar.finish_and_clear();
    // The rig as a file, without its true cameras, so the steps can be rerun by hand.
    let mut rig_file = rig.clone();
    for c in &mut rig_file.cameras {
        c.model = None;
    }
    write_atomic(
        &dir.join("demo.rig.toml"),
        rig_file.to_toml().as_bytes(),
        args.replace.force,
    )?;
    let sim_seconds = started.elapsed().as_secs_f64();
    // 2. Calibrate the cameras from the marker sequence.
    let calibrated = calibrate_cameras(&rig, &recording)
        .with_context(|| format!("reading the marker sequence of {}", recording.display()))?;
    let mut cameras = Vec::new();
    let mut camera_files = Vec::new();
    let mut camera_results = Vec::new();
    let own = calibrated.clone();
    for (rc, c) in rig.cameras.iter().zip(calibrated) {
        let file = c
            .result
            .with_context(|| format!("calibrating camera {}", rc.id))?;
        write_atomic(
            &dir.join(format!("{}.json", rc.id)),
            file.to_json().as_bytes(),
            args.replace.force,
        )?;
        let truth_model = rc.model.expect("the paper rig has true cameras");
        camera_results.push(CameraResult {
            id: rc.id.clone(),
            markers: c.observations.ids.len(),
            rms_px: file
                .calibration
                .as_ref()
                .map_or(f64::NAN, |c| c.stats.rms_px),
            check: check_camera(&truth_model, &file),
        });
        cameras.push(file.camera);
        camera_files.push(file);
    }
    // 2b. The rig self-calibrated: the cameras' own calibrations refined with the spot frames.
    let mut pipeline = PipelineOptions::for_rig(&rig);
    let reference = if args.no_self_calibration {
        gyrocal_io::budget::Reference::new(&rig, &camera_files)
            .context("the uncertainty budget's reference")?
    } else {
        let sc = gyrocal_io::self_calibration::self_calibrate(&rig, &recording, own, &pipeline)
            .with_context(|| format!("self-calibrating the rig from {}", recording.display()))?;
        // The adjusted cameras replace the own calibrations just written (the camera checks
        // above are of those).
        for (rc, file) in rig
            .cameras
            .iter()
            .zip(crate::calibrate_rig::camera_files(&sc))
        {
            write_atomic(
                &dir.join(format!("{}.json", rc.id)),
                file.to_json().as_bytes(),
                true,
            )?;
        }
        write_atomic(
            &dir.join(crate::calibrate_rig::ADJUSTMENT_FILE),
            serde_json::to_string_pretty(&gyrocal_io::self_calibration::to_json(&sc, &rig))?
                .as_bytes(),
            args.replace.force,
        )?;
        if !args.print.json {
            print!("{}", crate::calibrate_rig::summary(&sc, &rig));
        }
        let reference = gyrocal_io::budget::Reference::from_adjustment(&sc.adjustment, &rig);
        cameras = reference.cameras.clone();
        pipeline.association.attitude.geometry = reference.beams;
        reference
    };
    let cal_seconds = started.elapsed().as_secs_f64() - sim_seconds;
    // 3. The attitude trajectory with the calibrated cameras.
    let by_stamp: BTreeMap<i128, usize> = truth
        .frames
        .iter()
        .enumerate()
        .map(|(i, f)| (i128::from(f.stamp_ns), i))
        .collect();
    let watches: BTreeMap<String, [usize; 2]> = rig
        .cameras
        .iter()
        .map(|c| (c.id.clone(), c.watches.spot_indices()))
        .collect();
    let out = dir.join("demo.attitude.mcap");
    let csv = dir.join("demo.attitude.csv");
    let mut writer = AttitudeWriter::create(&out, &csv, &rig, &cameras, args.replace.force)?;
    let mut check = AttitudeCheck::default();
    let mut att_samples = Vec::new();
    let mut frames = Vec::new();
    let mut t0 = None;
    let mut unmatched = 0usize;
    let att_bar = bar(args.progress.quiet || args.print.json, 1000, "attitude");
    let summary: PipelineSummary = process_recording(
        &rig,
        &cameras,
        &recording,
        &pipeline,
        &mut |r| {
            if r.result.is_ok() {
                let t = *t0.get_or_insert(r.stamp_ns);
                att_samples.extend(attitude_sample(r, t));
                frames.push(FrameBlobs {
                    stamp_ns: r.stamp_ns,
                    blobs: r.blobs.clone(),
                });
            }
            match by_stamp.get(&r.stamp_ns) {
                Some(&i) => {
                    let t = &truth.frames[i];
                    check.add(r, t, all_visible(t, &watches));
                }
                None => unmatched += 1,
            }
            writer.write(r).map_err(|e| e.to_string())
        },
        &mut |p| att_bar.set_position((p.fraction * 1000.0) as u64),
    )
    .with_context(|| format!("computing the attitude from {}", recording.display()))?;
    att_bar.finish_and_clear();
    writer.finish()?;
    let att_seconds = started.elapsed().as_secs_f64() - sim_seconds - cal_seconds;
    // 4. The gyro against the attitude.
    let g = truth
        .gyro
        .as_ref()
        .context("the simulation has no gyro")?
        .options;
    let gyro_truth = GyroModel {
        k: Matrix3::from_fn(|i, j| g.k[i][j]),
        bias: Vector3::from(g.bias),
        g_sensitivity: Matrix3::from_fn(|i, j| g.g_sensitivity[i][j]),
        time_offset_s: g.clock_offset_s,
        ..GyroModel::IDEAL
    };
    let t0 = t0.context("no frame gave a pose")?;
    let range = args.model.gyro_range.or(Some(g.range));
    let (gyro_samples, gyro_stats) = read_gyro(&recording, &rig.topics.gyro, t0, range)?;
    let gyro = gyrocal_io::gyro::fit_gyro(&att_samples, &gyro_samples, gyro_stats, &fit_options)?;
    let gyro = with_budget_of(
        gyro,
        &gyro_samples,
        &frames,
        t0,
        &rig,
        &reference,
        &fit_options,
    )
    .context("the uncertainty budget")?;
    let certificate = match &args.certificate {
        Some(d) => {
            write_atomic(
                &d.join(gyrocal_io::run::GYRO_FILE),
                serde_json::to_string_pretty(&gyro.to_json())?.as_bytes(),
                args.replace.force,
            )?;
            gyrocal_plot::write_gyro_plots(
                d,
                &att_samples,
                &gyro_samples,
                &fit_options,
                &gyro,
                args.replace.force,
            )?;
            let html = d.join(crate::certificate::CERTIFICATE_HTML);
            let cert = crate::certificate::write(
                d,
                Some(&out),
                Some(&recording),
                Some(&d.join("demo.rig.toml")),
                &args.certificate_args,
                &html,
                args.replace.force,
            )?;
            Some((cert, html))
        }
        None => None,
    };
    let (gyro_nse, gyro_params) = check_gyro(&gyro.fit, &gyro_truth).unwrap_or((f64::NAN, 0));
    let gyro_nse_total = gyro
        .budget
        .as_ref()
        .and_then(|b| check_gyro_with(&gyro.fit, &b.covariance_total, &gyro_truth))
        .map_or(f64::NAN, |(n, _)| n);
    let e = gyro.fit.model.to_vector() - gyro_truth.to_vector();
    let sd = gyro.fit.std().to_vector();
    let worst_gyro = (0..e.len())
        .filter(|&p| sd[p] > 0.0)
        .map(|p| (e[p] / sd[p]).abs())
        .fold(0.0, f64::max);
    let gyro_seconds = started.elapsed().as_secs_f64() - sim_seconds - cal_seconds - att_seconds;
    if unmatched > 0 {
        bail!("{unmatched} frames of the attitude output have no frame of the truth");
    }
    if check.frames == 0 {
        bail!("no frame gave a pose: {summary:?}");
    }
    let arcsec = |v: f64| v.to_degrees() * 3600.0;
    if args.print.json {
        let out = serde_json::json!({
            "seed": args.seed,
            "bin": args.bin,
            "directory": args.keep,
            "cameras": camera_results,
            "pipeline": summary,
            "attitude": {
                "frames": check.frames,
                "missed": check.missed,
                "not_visible": check.not_visible,
                "invented": check.invented,
                "swapped": check.swapped,
                "rotation_nse": check.rotation_nse(),
                "position_nse": check.position_nse(),
                "rms_arcsec": check.euler_rms().map(arcsec),
                "reported_std_arcsec": check.euler_reported().map(arcsec),
            },
            "gyro": {
                "nse": gyro_nse,
                "nse_total": gyro_nse_total,
                "parameters": gyro_params,
                "max_normalised_error": worst_gyro,
                "time_offset_error_us": e[21] * 1e6,
                "report": gyro.to_json(),
            },
            "seconds": {
                "simulate": sim_seconds,
                "calibrate": cal_seconds,
                "attitude": att_seconds,
                "gyro": gyro_seconds,
            },
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }
    println!(
        "Simulated the paper's rig ({} x {} px cameras, seed {}): {} calibration frames, then {} \
         frames ({} s at {} Hz) of the model moving over yaw +-45, pitch +-30, roll +-40 deg; \
         {:.1} s.",
        rig.cameras[0].sensor.width,
        rig.cameras[0].sensor.height,
        args.seed,
        truth.calibration_frames.len(),
        truth.frames.len(),
        args.duration_s,
        args.rate_hz,
        sim_seconds
    );
    println!();
    println!(
        "Cameras, calibrated from the recording's marker sequence ({cal_seconds:.1} s). NSE: the \
         11 parameters' error against the truth, normalised by their reported covariance (mean 11 \
         when the covariance is right):"
    );
    println!(
        "  {:<6} {:>8} {:>10} {:>8} {:>14}",
        "camera", "markers", "rms px", "NSE", "max |err|/std"
    );
    for c in &camera_results {
        match &c.check {
            Some(k) => println!(
                "  {:<6} {:>8} {:>10.5} {:>8.2} {:>14.2}",
                c.id, c.markers, c.rms_px, k.nse, k.max_normalised_error
            ),
            None => println!(
                "  {:<6} {:>8} {:>10.5} {:>8} {:>14}",
                c.id, c.markers, c.rms_px, "-", "-"
            ),
        }
    }
    println!();
    println!("Attitude from the images with the calibrated cameras ({att_seconds:.1} s):");
    crate::attitude::print_summary(&summary);
    println!(
        "  against the truth: {} frames compared, {} visible frames missed, {} frames with a spot \
         off screen correctly skipped, {} poses where a spot was not visible, {} with beams swapped",
        check.frames, check.missed, check.not_visible, check.invented, check.swapped
    );
    let rms = check.euler_rms().map(arcsec);
    let rep = check.euler_reported().map(arcsec);
    println!(
        "  {:<8} {:>14} {:>18}",
        "angle", "RMS error \"", "reported std \""
    );
    for (i, name) in ["yaw", "pitch", "roll"].iter().enumerate() {
        println!("  {:<8} {:>14.3} {:>18.3}", name, rms[i], rep[i]);
    }
    println!(
        "  mean NSE of the rotation {:.3}, of the position {:.3} (3 when the reported \
         covariance is right)",
        check.rotation_nse(),
        check.position_nse()
    );
    println!();
    println!(
        "Gyro (tactical grade, {} Hz, clock offset {} us) against that attitude ({gyro_seconds:.1} s):",
        g.rate_hz,
        g.clock_offset_s * 1e6
    );
    crate::calibrate_gyro::print_result(&gyro);
    let deg_h = std::f64::consts::PI / 180.0 / 3600.0;
    println!(
        "  truth: scale-factor errors (ppm) {:+.1} {:+.1} {:+.1}; bias (deg/h) {:+.4} {:+.4} {:+.4}; clock offset {:.2} us",
        (g.k[0][0] - 1.0) * 1e6,
        (g.k[1][1] - 1.0) * 1e6,
        (g.k[2][2] - 1.0) * 1e6,
        g.bias[0] / deg_h,
        g.bias[1] / deg_h,
        g.bias[2] / deg_h,
        g.clock_offset_s * 1e6
    );
    println!(
        "  against the truth: NSE {gyro_nse:.2} over {gyro_params} parameters ({gyro_params} when the covariance is right), largest |error|/std {worst_gyro:.2}, clock offset error {:.2} us",
        e[21] * 1e6
    );
    println!(
        "  with the reference's budget (total covariance): NSE {gyro_nse_total:.2} over {gyro_params} parameters"
    );
    if let Some((cert, html)) = &certificate {
        crate::certificate::print_summary(cert, html, args.certificate_args.pdf.as_deref());
    }
    match keep {
        Some(d) => println!(
            "\nFiles in {}: demo.mcap (recording), demo.truth.json, demo.rig.toml, <camera>.json, \
             demo.attitude.mcap and .csv{}.",
            d.display(),
            if certificate.is_some() {
                ", gyro.json, the plots and certificate.html"
            } else {
                ""
            }
        ),
        None => println!("\n(--keep DIR keeps the recording, the truth and the results.)"),
    }
    Ok(())
}
