//! `gyrocal attitude`: the model's attitude trajectory from a recording of the rig's cameras.

use anyhow::{Context, Result, bail};
use gyrocal_core::camera::Camera;
use gyrocal_io::CameraFile;
use gyrocal_io::files::rig::Rig;
use gyrocal_io::pipeline::{OnError, PipelineOptions, PipelineProgress, PipelineSummary};
use gyrocal_io::run::AttitudeOutput;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Options of `attitude`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Rig file (TOML, docs/rig.md).
    pub rig: PathBuf,
    /// Recording (MCAP) of the rig's cameras.
    pub recording: PathBuf,
    /// Output MCAP (poses, Euler angles, spots; docs/recording-format.md).
    #[arg(short, long)]
    pub output: PathBuf,
    /// Output CSV, one row per frame. Default: OUTPUT with the extension `.csv`.
    #[arg(long)]
    pub csv: Option<PathBuf>,
    #[command(flatten)]
    pub cameras: crate::flags::CamerasDir,
    /// On an undecodable image: `skip` the frame (reported) or `stop`.
    #[arg(long, default_value = "skip", value_parser = ["skip", "stop"])]
    pub on_error: String,
    /// Earliest log time to read (ns).
    #[arg(long)]
    pub start_ns: Option<u64>,
    /// Latest log time to read (ns).
    #[arg(long)]
    pub end_ns: Option<u64>,
    /// Images whose header stamps differ by at most this much form one frame (ns).
    #[arg(long, default_value_t = 1_000_000)]
    pub sync_tolerance_ns: u64,
    /// Worker threads (0: one per core).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    #[command(flatten)]
    pub live: crate::flags::Live,
    #[command(flatten)]
    pub replace: crate::flags::Force,
    #[command(flatten)]
    pub print: crate::flags::Json,
    #[command(flatten)]
    pub progress: crate::flags::Quiet,
}

/// The calibrated cameras, in the rig's order.
pub fn load_cameras(rig: &Rig, dir: Option<&Path>) -> Result<Vec<Camera>> {
    Ok(load_camera_files(rig, None, dir)?
        .into_iter()
        .map(|f| f.camera)
        .collect())
}

/// The cameras' files, in the rig's order: `<id>.json` in `dir`, or the rig's `calibration`
/// files (relative to `rig_path`'s directory; without `rig_path`, the rig's loaded models
/// without their calibration records).
pub fn load_camera_files(
    rig: &Rig,
    rig_path: Option<&Path>,
    dir: Option<&Path>,
) -> Result<Vec<CameraFile>> {
    rig.cameras
        .iter()
        .map(|c| {
            let from_file = |p: PathBuf| -> Result<CameraFile> {
                let file = CameraFile::read(&p)
                    .with_context(|| format!("camera {}: reading {}", c.id, p.display()))?;
                if file.camera.sensor != c.sensor {
                    bail!(
                        "camera {}: {} is for a different sensor than the rig's",
                        c.id,
                        p.display()
                    );
                }
                Ok(file)
            };
            match (dir, rig_path.and_then(Path::parent), &c.calibration) {
                (Some(d), _, _) => from_file(d.join(format!("{}.json", c.id))),
                (None, Some(base), Some(f)) => from_file(base.join(f)),
                _ => c
                    .model
                    .map(|camera| CameraFile {
                        format: gyrocal_io::files::camera_file::CAMERA_FORMAT.to_owned(),
                        camera,
                        calibration: None,
                    })
                    .ok_or_else(|| {
                        anyhow::anyhow!(
                            "camera {} has no calibration: give it a `calibration` file in the \
                             rig, or --cameras DIR with {}.json (from `gyrocal calibrate-cameras`)",
                            c.id,
                            c.id
                        )
                    }),
            }
        })
        .collect()
}

/// The attitude's progress bar (hidden when `quiet`).
pub fn attitude_bar(quiet: bool) -> ProgressBar {
    let bar = if quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(1000)
    };
    bar.set_style(
        ProgressStyle::with_template(
            "attitude {bar:40} {percent:>3}% {msg} ({elapsed_precise}, eta {eta})",
        )
        .expect("a valid template"),
    );
    bar
}

/// Shows the pipeline's progress on `bar`.
pub fn show_progress(bar: &ProgressBar, p: &PipelineProgress) {
    bar.set_position((p.fraction * 1000.0) as u64);
    bar.set_message(format!("{} frames, {} posed", p.frames, p.posed));
}

/// Runs the pipeline into the two outputs (`gyrocal_io::run::write_attitude`) with a progress
/// bar; returns the summary.
pub fn run_attitude(
    rig: &Rig,
    cameras: &[Camera],
    recording: &Path,
    output: AttitudeOutput<'_>,
    options: &PipelineOptions,
    quiet: bool,
) -> Result<PipelineSummary> {
    let bar = attitude_bar(quiet);
    let summary =
        gyrocal_io::run::write_attitude(rig, cameras, recording, output, options, &mut |p| {
            show_progress(&bar, p)
        })?;
    bar.finish_and_clear();
    Ok(summary)
}

pub fn run(args: &Args) -> Result<()> {
    let rig = Rig::read(&args.rig)?;
    let cameras = args.cameras.load(&rig)?;
    let csv = args
        .csv
        .clone()
        .unwrap_or_else(|| args.output.with_extension("csv"));
    if csv == args.output {
        bail!("the CSV and the MCAP output must differ");
    }
    let options = PipelineOptions {
        on_error: if args.on_error == "stop" {
            OnError::Stop
        } else {
            OnError::Skip
        },
        start_ns: args.start_ns,
        end_ns: args.end_ns,
        sync_tolerance_ns: args.sync_tolerance_ns,
        threads: args.threads,
        ..PipelineOptions::for_rig(&rig)
    };
    let live = args.live.start()?;
    let started = Instant::now();
    let summary = run_attitude(
        &rig,
        &cameras,
        &args.recording,
        AttitudeOutput {
            mcap: &args.output,
            csv: &csv,
            force: args.replace.force,
            live: live.as_ref().map(|l| l.sink()),
        },
        &options,
        args.progress.quiet || args.print.json,
    )?;
    let seconds = started.elapsed().as_secs_f64();
    if args.print.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({
                "summary": summary,
                "mcap": args.output,
                "csv": csv,
                "seconds": seconds,
                "peak_rss_bytes": peak_rss_bytes(),
            }))?
        );
    } else {
        print_summary(&summary);
        println!(
            "wrote {} and {} in {seconds:.1} s",
            args.output.display(),
            csv.display()
        );
    }
    if summary.posed == 0 {
        bail!(
            "no frame of {} gave a pose ({} frames read; see the reasons on /gyrocal/skipped)",
            args.recording.display(),
            summary.frames
        );
    }
    Ok(())
}

/// The process's peak resident memory (Linux: `VmHWM` of `/proc/self/status`), for the memory
/// benchmark; `None` where the system does not say.
pub fn peak_rss_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// The summary as text.
pub fn print_summary(s: &PipelineSummary) {
    println!(
        "{} frames: {} with a pose; skipped: {} incomplete, {} undecodable, {} not associated, \
         {} pose failures; {} calibration-sequence images left out",
        s.frames,
        s.posed,
        s.incomplete,
        s.decode_errors,
        s.unassociated,
        s.pose_errors,
        s.calibration_images
    );
    if s.stray_frames > 0 {
        println!(
            "{} blobs in {} posed frames set aside as stray light (ghosts, reflections, lamps): \
             left over once both spots of their screen were paired by its two cameras",
            s.stray_blobs, s.stray_frames
        );
    }
    // The cameras whose gain the rig does not give: what the spots were fitted with.
    for n in &s.noise {
        println!("{}", n.summary());
    }
    // The cameras whose spots speckle: the speckle their fits carry (and the cameras where
    // more than a few spots show excess noise without a speckle pooled).
    for sp in s
        .speckle
        .iter()
        .filter(|sp| sp.speckle.is_some() || sp.spots[1] * 20 > sp.spots[0])
    {
        println!("{}", sp.summary());
    }
    // The screens' stereo scatter against their centroids' covariances.
    for st in &s.stereo {
        println!("{}", st.summary());
    }
}
