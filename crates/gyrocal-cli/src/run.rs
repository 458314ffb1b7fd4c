//! `gyrocal run`: the whole chain on a recording: the rig self-calibrated from its marker
//! sequence and spot frames (or each camera from its markers), the attitude from its images, the
//! gyro against the attitude with the reference's uncertainty budget; every result into one
//! directory.

use anyhow::{Context, Result, bail};
use gyrocal_io::files::rig::Rig;
use gyrocal_io::gyro::{read_attitude, read_gyro};
use gyrocal_io::pipeline::PipelineOptions;
use gyrocal_io::pipeline::markers::calibrate_cameras;
use gyrocal_output::write_atomic;
use std::path::PathBuf;

/// Options of `run`.
#[derive(Debug, clap::Args)]
#[command(mut_arg("json", |a| a.help("Print the gyro report as JSON")))]
#[command(mut_arg("quiet", |a| a.help("No progress bars")))]
pub struct Args {
    /// Rig file (TOML, docs/rig.md).
    pub rig: PathBuf,
    /// Recording (MCAP): the marker sequence, the spot images and the gyro.
    pub recording: PathBuf,
    /// Output directory: `<camera>.json`, `rig-adjustment.json` (with self-calibration),
    /// `attitude.mcap`, `attitude.csv`, `gyro.json`, `allan.png`, `residuals.png`.
    #[arg(short, long)]
    pub output_dir: PathBuf,
    /// Calibrate each camera from its own markers only, without the rig's self-calibration
    /// (the bundle adjustment of markers and spot frames together).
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

pub fn run(args: &Args) -> Result<()> {
    let rig = Rig::read(&args.rig)?;
    let dir = &args.output_dir;
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let gyro_json = dir.join("gyro.json");
    if !args.replace.force && gyro_json.exists() {
        bail!(
            "{} already exists; pass --force to replace it",
            gyro_json.display()
        );
    }
    gyrocal_plot::check_plot_paths(dir, args.replace.force)?;
    let options = args.model.fit_options()?;
    // 1. Cameras: each from its markers, then (by default) the rig self-calibrated.
    let calibrated = calibrate_cameras(&rig, &args.recording).with_context(|| {
        format!(
            "reading the marker sequence of {}",
            args.recording.display()
        )
    })?;
    let mut files = Vec::new();
    let mut marker_counts = Vec::new();
    for (rc, c) in rig.cameras.iter().zip(&calibrated) {
        let file = c
            .result
            .clone()
            .with_context(|| format!("calibrating camera {}", rc.id))?;
        marker_counts.push(c.observations.ids.len());
        files.push(file);
    }
    let mut pipeline = PipelineOptions::for_rig(&rig);
    let (cameras, reference) = if args.no_self_calibration {
        for ((rc, file), n) in rig.cameras.iter().zip(&files).zip(&marker_counts) {
            let path = dir.join(format!("{}.json", rc.id));
            write_atomic(&path, file.to_json().as_bytes(), args.replace.force)?;
            if !args.print.json {
                println!(
                    "camera {}: {} markers, rms {:.4} px -> {}",
                    rc.id,
                    n,
                    file.calibration
                        .as_ref()
                        .map_or(f64::NAN, |k| k.stats.rms_px),
                    path.display()
                );
            }
        }
        let reference = gyrocal_io::budget::Reference::new(&rig, &files)
            .context("the uncertainty budget's reference")?;
        (
            files.iter().map(|f| f.camera).collect::<Vec<_>>(),
            reference,
        )
    } else {
        let sc = gyrocal_io::self_calibration::self_calibrate(
            &rig,
            &args.recording,
            calibrated,
            &pipeline,
        )
        .with_context(|| {
            format!(
                "self-calibrating the rig from {} (--no-self-calibration calibrates each camera                  on its own)",
                args.recording.display()
            )
        })?;
        for (rc, file) in rig
            .cameras
            .iter()
            .zip(crate::calibrate_rig::camera_files(&sc))
        {
            let path = dir.join(format!("{}.json", rc.id));
            write_atomic(&path, file.to_json().as_bytes(), args.replace.force)?;
        }
        let adj_path = dir.join(crate::calibrate_rig::ADJUSTMENT_FILE);
        let json = gyrocal_io::self_calibration::to_json(&sc, &rig);
        write_atomic(
            &adj_path,
            serde_json::to_string_pretty(&json)?.as_bytes(),
            args.replace.force,
        )?;
        if !args.print.json {
            print!("{}", crate::calibrate_rig::summary(&sc, &rig));
            println!("  -> the adjusted cameras and {}", adj_path.display());
        }
        let reference = gyrocal_io::budget::Reference::from_adjustment(&sc.adjustment, &rig);
        pipeline.association.attitude.geometry = reference.beams;
        (reference.cameras.clone(), reference)
    };
    // 2. Attitude.
    let att_mcap = dir.join("attitude.mcap");
    let att_csv = dir.join("attitude.csv");
    let summary = crate::attitude::run_attitude(
        &rig,
        &cameras,
        &args.recording,
        &att_mcap,
        &att_csv,
        &pipeline,
        args.replace.force,
        args.progress.quiet || args.print.json,
    )?;
    if !args.print.json {
        crate::attitude::print_summary(&summary);
    }
    if summary.posed == 0 {
        bail!("no frame of {} gave a pose", args.recording.display());
    }
    // 3. Gyro, from the attitude as written.
    let (att, t0) = read_attitude(&att_mcap)?;
    let (gyro, stats) = read_gyro(&args.recording, &rig.topics.gyro, t0, args.model.gyro_range)
        .with_context(|| format!("reading the gyro of {}", args.recording.display()))?;
    let result = gyrocal_io::gyro::fit_gyro(&att, &gyro, stats, &options)?;
    // 4. The reference's errors carried into the gyro's uncertainty.
    let frames = gyrocal_io::gyro::read_frame_blobs(&att_mcap, &rig.camera_ids())?;
    let result =
        gyrocal_io::budget::with_budget_of(result, &gyro, &frames, t0, &rig, &reference, &options)
            .context("the uncertainty budget")?;
    let json = result.to_json();
    write_atomic(
        &gyro_json,
        serde_json::to_string_pretty(&json)?.as_bytes(),
        args.replace.force,
    )?;
    let plots =
        gyrocal_plot::write_gyro_plots(dir, &att, &gyro, &options, &result, args.replace.force)?;
    if args.print.json {
        println!("{}", serde_json::to_string_pretty(&json)?);
    } else {
        crate::calibrate_gyro::print_result(&result);
        crate::calibrate_gyro::print_plots(&plots);
        println!(
            "wrote the cameras, {}, {} and {}",
            att_mcap.display(),
            att_csv.display(),
            gyro_json.display()
        );
    }
    Ok(())
}
