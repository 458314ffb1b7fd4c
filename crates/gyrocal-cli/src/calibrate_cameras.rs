//! `gyrocal calibrate-cameras`: every camera of a rig from the marker sequence of a recording.

use anyhow::{Context, Result, bail};
use gyrocal_io::files::rig::Rig;
use gyrocal_io::pipeline::markers::calibrate_cameras;
use gyrocal_output::write_atomic;
use std::path::PathBuf;

/// Options of `calibrate-cameras`.
#[derive(Debug, clap::Args)]
#[command(mut_arg("force", |a| a.help("Replace existing camera files")))]
#[command(mut_arg("json", |a| a.help("Print machine-readable JSON (one camera file per camera) instead of tables")))]
pub struct Args {
    /// Rig file (TOML, docs/rig.md): cameras, markers and topics.
    pub rig: PathBuf,
    /// Recording (MCAP) with the camera calibration sequence (one marker lit per frame).
    pub recording: PathBuf,
    /// Directory for the camera files (`<camera id>.json`); default beside the recording.
    #[arg(short, long)]
    pub output_dir: Option<PathBuf>,
    #[command(flatten)]
    pub replace: crate::flags::Force,
    #[command(flatten)]
    pub print: crate::flags::Json,
}

pub fn run(args: &Args) -> Result<()> {
    let rig = Rig::read(&args.rig)?;
    let dir = match &args.output_dir {
        Some(d) => d.clone(),
        None => args
            .recording
            .parent()
            .map(PathBuf::from)
            .unwrap_or_else(|| PathBuf::from(".")),
    };
    // Every destination is checked before the work, so a refused run writes nothing rather
    // than some cameras.
    if !args.replace.force
        && let Some(p) = rig
            .cameras
            .iter()
            .map(|c| dir.join(format!("{}.json", c.id)))
            .find(|p| p.exists())
    {
        bail!("{} already exists; pass --force to replace it", p.display());
    }
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let calibrated = calibrate_cameras(&rig, &args.recording).with_context(|| {
        format!(
            "reading the marker sequence of {}",
            args.recording.display()
        )
    })?;
    let mut files = Vec::new();
    let mut failures = Vec::new();
    for (cam, c) in rig.cameras.iter().zip(calibrated) {
        let obs = &c.observations;
        match c.result {
            Ok(file) => {
                let path = dir.join(format!("{}.json", cam.id));
                write_atomic(&path, file.to_json().as_bytes(), args.replace.force)?;
                if !args.print.json {
                    println!(
                        "camera {} ({}): {} markers seen, {} not in view, {} ambiguous frames left out; written to {}",
                        cam.id,
                        cam.topic,
                        obs.ids.len(),
                        obs.unseen,
                        obs.ambiguous,
                        path.display()
                    );
                    print!(
                        "{}",
                        crate::report::calibration_table(&file, cam.model.as_ref())
                    );
                    println!();
                }
                files
                    .push(serde_json::json!({ "camera_id": cam.id, "file": path, "camera": file }));
            }
            Err(e) => failures.push(format!(
                "camera {} ({} markers seen): {e}",
                cam.id,
                obs.ids.len()
            )),
        }
    }
    if args.print.json {
        println!(
            "{}",
            serde_json::to_string_pretty(
                &serde_json::json!({ "cameras": files, "failures": failures })
            )?
        );
    }
    if !failures.is_empty() {
        bail!(
            "{} of {} cameras could not be calibrated:\n  {}",
            failures.len(),
            rig.cameras.len(),
            failures.join("\n  ")
        );
    }
    Ok(())
}
