//! `gyrocal calibrate-rig`: the rig's self-calibration from a recording, the marker sequence and
//! the spot frames together (docs/uncertainty.md).

use anyhow::{Context, Result, bail};
use gyrocal_io::files::rig::Rig;
use gyrocal_io::pipeline::PipelineOptions;
use gyrocal_io::pipeline::markers::calibrate_cameras;
use gyrocal_io::self_calibration::{SelfCalibration, self_calibrate, to_json};
use gyrocal_output::write_atomic;
use std::path::{Path, PathBuf};

pub use gyrocal_io::self_calibration::{ADJUSTMENT_FILE, camera_files};

/// Options of `calibrate-rig`.
#[derive(Debug, clap::Args)]
#[command(mut_arg("force", |a| a.help("Replace existing output files")))]
#[command(mut_arg("json", |a| a.help("Print the adjustment as JSON instead of tables")))]
pub struct Args {
    /// Rig file (TOML, docs/rig.md), with the markers' survey uncertainty.
    pub rig: PathBuf,
    /// Recording (MCAP): the marker sequence and the spot images.
    pub recording: PathBuf,
    /// Output directory: the adjusted `<camera id>.json` and `rig-adjustment.json`.
    #[arg(short, long)]
    pub output_dir: PathBuf,
    #[command(flatten)]
    pub replace: crate::flags::Force,
    #[command(flatten)]
    pub print: crate::flags::Json,
}

/// Each camera's own calibration, then the frames posed with them, then the adjustment.
pub fn self_calibrate_recording(rig: &Rig, recording: &Path) -> Result<SelfCalibration> {
    let calibrated = calibrate_cameras(rig, recording)
        .with_context(|| format!("reading the marker sequence of {}", recording.display()))?;
    self_calibrate(rig, recording, calibrated, &PipelineOptions::for_rig(rig))
        .with_context(|| format!("self-calibrating the rig from {}", recording.display()))
}

pub fn run(args: &Args) -> Result<()> {
    let rig = Rig::read(&args.rig)?;
    let dir = &args.output_dir;
    let mut outputs: Vec<PathBuf> = rig
        .cameras
        .iter()
        .map(|c| dir.join(format!("{}.json", c.id)))
        .collect();
    outputs.push(dir.join(ADJUSTMENT_FILE));
    if !args.replace.force
        && let Some(p) = outputs.iter().find(|p| p.exists())
    {
        bail!("{} already exists; pass --force to replace it", p.display());
    }
    let sc = self_calibrate_recording(&rig, &args.recording)?;
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    for (file, path) in camera_files(&sc).iter().zip(&outputs) {
        write_atomic(path, file.to_json().as_bytes(), args.replace.force)?;
    }
    let json = to_json(&sc, &rig);
    let adjustment = dir.join(ADJUSTMENT_FILE);
    write_atomic(
        &adjustment,
        serde_json::to_string_pretty(&json)?.as_bytes(),
        args.replace.force,
    )?;
    if args.print.json {
        println!("{}", serde_json::to_string_pretty(&json)?);
    } else {
        print!("{}", summary(&sc, &rig));
        println!(
            "wrote the adjusted cameras and {} to {}",
            ADJUSTMENT_FILE,
            dir.display()
        );
    }
    Ok(())
}

/// The adjustment in a few lines: per camera its residuals and how far it moved, the beams, and
/// the markers whose survey the images contradict.
pub fn summary(sc: &SelfCalibration, rig: &Rig) -> String {
    use std::fmt::Write;
    let adj = &sc.adjustment;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "self-calibration: {} frames, {} marker views, {} iterations, chi-square {:.1} for {} degrees of freedom, {} spot observations left out",
        sc.frames,
        adj.camera_residuals
            .iter()
            .map(|r| r.markers)
            .sum::<usize>(),
        adj.iterations,
        adj.cost,
        adj.degrees_of_freedom,
        adj.outliers
    );
    for (c, rc) in rig.cameras.iter().enumerate() {
        let r = &adj.camera_residuals[c];
        let o = adj.camera_offset(c);
        let sd = |k: usize| adj.covariance[(o + k, o + k)].sqrt();
        let before = &sc.per_camera[c].camera;
        let after = &adj.cameras[c];
        let _ = writeln!(
            s,
            "  camera {}: markers {} at {:.4} px rms, spots {} at {:.4} px rms (chi-square/coordinate {:.2}); f {:.4} mm +- {:.4} (moved {:+.4}), tz {:.2} mm +- {:.2} (moved {:+.2})",
            rc.id,
            r.markers,
            r.marker_rms_px,
            r.spots,
            r.spot_rms_px,
            r.spot_chi2_per_coordinate,
            after.f,
            sd(6),
            after.f - before.f,
            after.translation.z,
            sd(5),
            after.translation.z - before.translation.z,
        );
    }
    let [ka, kb] = adj.angle_offsets();
    let sd = |k: Option<usize>| {
        k.map_or_else(
            || "exact".to_owned(),
            |k| format!("{:.2e}", adj.covariance[(k, k)].sqrt()),
        )
    };
    let _ = writeln!(
        s,
        "  beams: alpha {:.6} rad +- {}, beta {:.6} rad +- {}, separation {:.3} mm +- {:.3}",
        adj.geometry.alpha,
        sd(ka),
        adj.geometry.beta,
        sd(kb),
        adj.separation_mm,
        adj.covariance[(adj.separation_offset(), adj.separation_offset())].sqrt()
    );
    let bad: Vec<_> = adj
        .marker_residuals
        .iter()
        .filter(|m| m.disagrees)
        .collect();
    if bad.is_empty() {
        let _ = writeln!(s, "  every marker's survey agrees with the images");
    }
    for m in bad {
        let _ = writeln!(
            s,
            "  marker {}: its survey disagrees with the images: the images put it ({:+.3}, {:+.3}, {:+.3}) mm from its surveyed position (chi-square {:.1} for 3 degrees of freedom; resurvey it or check its id)",
            m.id,
            m.moved_mm[0],
            m.moved_mm[1],
            m.moved_mm[2],
            m.survey_chi2.unwrap_or(f64::NAN)
        );
    }
    s
}
