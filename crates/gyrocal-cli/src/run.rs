//! `gyrocal run`: the whole chain on a recording: the rig self-calibrated from its marker
//! sequence and spot frames (or each camera from its markers), the attitude from its images, the
//! gyro against the attitude with the reference's uncertainty budget; every result into one
//! directory. The computation is `gyrocal_io::run`'s (shared with `gyrocal.run`); this parses
//! the arguments, prints each step as it ends, shows the progress and draws the plots.

use anyhow::{Context, Result, anyhow, bail};
use gyrocal_io::files::rig::Rig;
use gyrocal_io::pipeline::{PipelineProgress, PipelineSummary};
use gyrocal_io::run::{CamerasDone, RunError, RunHook, RunOptions, Stage};
use indicatif::ProgressBar;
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
    /// Also write the calibration certificate, `certificate.html` in the output directory (the
    /// unit, specification and PDF flags below; `gyrocal certificate` makes one later).
    #[arg(long)]
    pub certificate: bool,
    #[command(flatten)]
    pub certificate_args: crate::certificate::CertificateArgs,
    #[command(flatten)]
    pub live: crate::flags::Live,
    #[command(flatten)]
    pub replace: crate::flags::Force,
    #[command(flatten)]
    pub print: crate::flags::Json,
    #[command(flatten)]
    pub progress: crate::flags::Quiet,
}

/// Prints each step of the run as it ends (nothing with `--json`) and shows the attitude's
/// progress bar.
struct Printer<'a> {
    rig: &'a Rig,
    text: bool,
    quiet: bool,
    bar: Option<ProgressBar>,
}

impl RunHook for Printer<'_> {
    fn stage(&mut self, stage: Stage) {
        if stage == Stage::Attitude {
            self.bar = Some(crate::attitude::attitude_bar(self.quiet));
        }
    }

    fn cameras(&mut self, done: CamerasDone<'_>) {
        if !self.text {
            return;
        }
        match done {
            CamerasDone::PerCamera {
                files,
                markers,
                paths,
            } => {
                for (((rc, file), n), path) in
                    self.rig.cameras.iter().zip(files).zip(markers).zip(paths)
                {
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
            CamerasDone::SelfCalibrated {
                self_calibration,
                adjustment,
            } => {
                print!(
                    "{}",
                    crate::calibrate_rig::summary(self_calibration, self.rig)
                );
                println!("  -> the adjusted cameras and {}", adjustment.display());
            }
        }
    }

    fn attitude_progress(&mut self, p: &PipelineProgress) {
        if let Some(bar) = &self.bar {
            crate::attitude::show_progress(bar, p);
        }
    }

    fn attitude_done(&mut self, summary: &PipelineSummary) {
        if let Some(bar) = self.bar.take() {
            bar.finish_and_clear();
        }
        if self.text {
            crate::attitude::print_summary(summary);
        }
    }
}

/// The library's error with the command line's words where they differ (the flag that avoids
/// a failed self-calibration).
fn cli_error(e: RunError) -> anyhow::Error {
    match e {
        RunError::SelfCalibration { path, source } => anyhow!(source).context(format!(
            "self-calibrating the rig from {} (--no-self-calibration calibrates each camera                  on its own)",
            path.display()
        )),
        e => e.into(),
    }
}

pub fn run(args: &Args) -> Result<()> {
    let rig = Rig::read(&args.rig)?;
    let dir = &args.output_dir;
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let gyro_json = dir.join(gyrocal_io::run::GYRO_FILE);
    if !args.replace.force && gyro_json.exists() {
        bail!(
            "{} already exists; pass --force to replace it",
            gyro_json.display()
        );
    }
    gyrocal_plot::check_plot_paths(dir, args.replace.force)?;
    if args.certificate {
        let html = dir.join(crate::certificate::CERTIFICATE_HTML);
        args.certificate_args
            .check_before(&html, args.replace.force)?;
    }
    let live = args.live.start()?;
    let options = RunOptions {
        output_dir: dir.clone(),
        self_calibration: !args.no_self_calibration,
        fit: args.model.fit_options()?,
        gyro_range: args.model.gyro_range,
        force: args.replace.force,
        live: live.as_ref().map(|l| l.sink()),
    };
    let mut printer = Printer {
        rig: &rig,
        text: !args.print.json,
        quiet: args.progress.quiet || args.print.json,
        bar: None,
    };
    let run = gyrocal_io::run::run(&rig, &args.recording, &options, &mut printer);
    if let Some(bar) = printer.bar.take() {
        bar.finish_and_clear();
    }
    let run = run.map_err(cli_error)?;
    let result = &run.result;
    let plots = gyrocal_plot::write_gyro_plots(
        dir,
        &run.attitude,
        &run.gyro,
        &options.fit,
        result,
        args.replace.force,
    )?;
    let certificate = if args.certificate {
        let html = dir.join(crate::certificate::CERTIFICATE_HTML);
        let cert = crate::certificate::write(
            dir,
            None,
            Some(&args.recording),
            Some(&args.rig),
            &args.certificate_args,
            &html,
            args.replace.force,
        )?;
        Some((cert, html))
    } else {
        None
    };
    if args.print.json {
        println!("{}", serde_json::to_string_pretty(&result.to_json())?);
    } else {
        crate::calibrate_gyro::print_result(result);
        crate::calibrate_gyro::print_plots(&plots);
        if let Some((cert, html)) = &certificate {
            crate::certificate::print_summary(cert, html, args.certificate_args.pdf.as_deref());
        }
        println!(
            "wrote the cameras, {}, {} and {}",
            run.files.attitude_mcap.display(),
            run.files.attitude_csv.display(),
            run.files.gyro.display()
        );
    }
    Ok(())
}
