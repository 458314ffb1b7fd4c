//! `gyrocal run`: the whole chain on a recording: cameras from its marker sequence, the
//! attitude from its images, the gyro against the attitude; every result into one directory.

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
    /// Output directory: `<camera>.json`, `attitude.mcap`, `attitude.csv`, `gyro.json`,
    /// `allan.png`, `residuals.png`.
    #[arg(short, long)]
    pub output_dir: PathBuf,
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
    // 1. Cameras.
    let calibrated = calibrate_cameras(&rig, &args.recording).with_context(|| {
        format!(
            "reading the marker sequence of {}",
            args.recording.display()
        )
    })?;
    let mut cameras = Vec::new();
    let mut files = Vec::new();
    for (rc, c) in rig.cameras.iter().zip(calibrated) {
        let file = c
            .result
            .with_context(|| format!("calibrating camera {}", rc.id))?;
        let path = dir.join(format!("{}.json", rc.id));
        write_atomic(&path, file.to_json().as_bytes(), args.replace.force)?;
        if !args.print.json {
            println!(
                "camera {}: {} markers, rms {:.4} px -> {}",
                rc.id,
                c.observations.ids.len(),
                file.calibration
                    .as_ref()
                    .map_or(f64::NAN, |k| k.stats.rms_px),
                path.display()
            );
        }
        cameras.push(file.camera);
        files.push(file);
    }
    // 2. Attitude.
    let att_mcap = dir.join("attitude.mcap");
    let att_csv = dir.join("attitude.csv");
    let summary = crate::attitude::run_attitude(
        &rig,
        &cameras,
        &args.recording,
        &att_mcap,
        &att_csv,
        &PipelineOptions::for_rig(&rig),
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
    let result = gyrocal_io::budget::with_reference_budget(
        result, &gyro, &frames, t0, &rig, &files, &options,
    )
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
