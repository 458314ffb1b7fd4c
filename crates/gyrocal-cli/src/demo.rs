//! `gyrocal demo`: the whole job on simulated data with known truth.

use anyhow::{Context, Result};
use gyrocal_core::calibration::{CalibrationOptions, calibrate_tsai};
use gyrocal_io::CameraFile;
use gyrocal_io::sim::simulate_camera_calibration;

/// Options of `demo`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Seed of the simulation.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Image noise per coordinate (pixels).
    #[arg(long, default_value_t = 0.1)]
    pub noise_px: f64,
    /// Print machine-readable JSON.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: &Args) -> Result<()> {
    if !(args.noise_px.is_finite() && args.noise_px >= 0.0) {
        anyhow::bail!("--noise-px must be a finite, non-negative number of pixels");
    }
    let sim = simulate_camera_calibration(args.seed, args.noise_px);
    let cal = calibrate_tsai(
        &sim.world,
        &sim.image,
        &sim.truth.sensor,
        &CalibrationOptions::default(),
    )
    .context("calibrating the simulated camera")?;
    let file = CameraFile::calibrated(&cal, &sim.world, &sim.image);
    if args.json {
        let out = serde_json::json!({ "truth": sim.truth, "estimate": file });
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }
    println!(
        "Simulated camera: {} x {} px, {} markers on a three-level target, image noise {} px (seed {}).",
        sim.truth.sensor.width,
        sim.truth.sensor.height,
        sim.world.len(),
        sim.noise_px,
        args.seed
    );
    print!(
        "{}",
        crate::report::calibration_table(&file, Some(&sim.truth))
    );
    Ok(())
}
