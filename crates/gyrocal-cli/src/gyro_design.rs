//! `gyrocal uncertainty --gyro GRADE`: what a rig design gives a gyro calibration. A simulated
//! run of the design (the rig, its survey, the motion, the record's length, the gyro's grade) at
//! the spot level, calibrated both ways (each camera on its own, and the rig self-calibrated),
//! with the gyro's uncertainty budget: each main parameter's predicted total standard deviation
//! and its share by source.

use anyhow::{Context, Result, bail};
use gyrocal_core::gyro::GyroFitOptions;
use gyrocal_io::budget::REFERENCE_SOURCES;
use gyrocal_io::files::rig::Rig;
use gyrocal_sim::reference_run::{Calibration, ReferenceErrors, ReferenceRun, reference_run};
use gyrocal_sim::{Compression, GyroGrade, GyroOptions, SimOptions};
use std::fmt::Write as _;

const DEG: f64 = std::f64::consts::PI / 180.0;
const ARCSEC: f64 = DEG / 3600.0;
/// rad/s to deg/h.
const DEG_PER_H: f64 = 3600.0 / DEG;

/// The design to predict for (the flags of `uncertainty` that `--gyro` reads).
#[derive(Debug, Clone)]
pub struct Design {
    pub grade: GyroGrade,
    pub rig: Rig,
    pub errors: ReferenceErrors,
    pub seconds: f64,
    pub rate_hz: f64,
    pub amplitudes_deg: [f64; 3],
    pub seed: u64,
}

/// The main parameters predicted, in report units: `(name, unit scale, parameter indices)`.
type Quantity = (&'static str, f64, &'static [usize]);
const QUANTITIES: [Quantity; 4] = [
    ("scale factor (ppm)", 1e6, &[0, 4, 8]),
    ("misalignment (\")", 1.0 / ARCSEC, &[1, 2, 3, 5, 6, 7]),
    ("bias (deg/h)", DEG_PER_H, &[9, 10, 11]),
    ("clock offset (us)", 1e6, &[21]),
];

/// RMS over the quantity's parameters of `std`, in report units.
fn rms(std: &[f64], q: &Quantity) -> f64 {
    (q.2.iter().map(|&p| (std[p] * q.1).powi(2)).sum::<f64>() / q.2.len() as f64).sqrt()
}

fn calibration_name(c: Calibration) -> &'static str {
    match c {
        Calibration::PerCamera => "per camera",
        Calibration::SelfCalibrated => "self-calibrated",
    }
}

/// One calibration's prediction: per quantity, statistical, each source, reference, total.
fn prediction(run: &ReferenceRun) -> Vec<(String, serde_json::Value, Vec<Option<f64>>)> {
    QUANTITIES
        .iter()
        .map(|q| {
            let mut cells = vec![Some(rms(&run.budget.std_statistical, q))];
            let mut sources = serde_json::Map::new();
            for name in REFERENCE_SOURCES {
                let v = run
                    .budget
                    .sources
                    .iter()
                    .find(|s| s.name == name)
                    .map(|s| rms(&s.std, q));
                if let Some(v) = v {
                    sources.insert(name.to_owned(), serde_json::json!(v));
                }
                cells.push(v);
            }
            let reference = rms(&run.budget.std_reference, q);
            let total = rms(&run.budget.std_total, q);
            cells.push(Some(reference));
            cells.push(Some(total));
            let json = serde_json::json!({
                "statistical": cells[0],
                "sources": sources,
                "reference": reference,
                "total": total,
            });
            (q.0.to_owned(), json, cells)
        })
        .collect()
}

/// Runs the design both ways and prints (or returns as JSON) the prediction.
pub fn predict(d: &Design, json: bool) -> Result<()> {
    for (name, v) in [("--seconds", d.seconds), ("--rate-hz", d.rate_hz)] {
        if !(v.is_finite() && v > 0.0) {
            bail!("{name} must be a positive number");
        }
    }
    let mut options = SimOptions {
        seed: d.seed,
        duration_s: d.seconds,
        rate_hz: d.rate_hz,
        frames_per_marker: 0,
        compression: Compression::None,
        gyro: Some(GyroOptions::preset(d.grade)),
        ..SimOptions::default()
    };
    options.motion.yaw_rad = d.amplitudes_deg[0] * DEG;
    options.motion.pitch_rad = d.amplitudes_deg[1] * DEG;
    options.motion.roll_rad = d.amplitudes_deg[2] * DEG;
    let mut text = String::new();
    let _ = writeln!(
        text,
        "{} gyro, {} s at {} Hz, motion yaw +-{} pitch +-{} roll +-{} deg, marker survey {} mm, marker pixels {} px, beam angles {} rad:",
        d.grade.name(),
        d.seconds,
        d.rate_hz,
        d.amplitudes_deg[0],
        d.amplitudes_deg[1],
        d.amplitudes_deg[2],
        d.errors.survey_sigma_mm,
        d.errors.marker_pixel_sigma_px,
        d.errors.beam_sigma_rad
    );
    let mut out = serde_json::Map::new();
    for cal in [Calibration::PerCamera, Calibration::SelfCalibrated] {
        let run = reference_run(
            &d.rig,
            &options,
            &d.errors,
            cal,
            &GyroFitOptions::default(),
            d.seed,
        )
        .with_context(|| format!("the design's simulated run ({})", calibration_name(cal)))?;
        let rows = prediction(&run);
        let _ = writeln!(
            text,
            "  {} (predicted standard deviation, RMS over the axes, by source):",
            calibration_name(cal)
        );
        let _ = writeln!(
            text,
            "    {:<20} {:>11} {:>11} {:>11} {:>11} {:>11} {:>11} {:>11}",
            "",
            "statistical",
            "camera cal.",
            "survey",
            "beams",
            "spot frames",
            "reference",
            "total"
        );
        let mut entry = serde_json::Map::new();
        for (name, json, cells) in rows {
            let c: Vec<String> = cells
                .iter()
                .map(|v| v.map_or_else(|| "-".to_owned(), |x| format!("{x:.3}")))
                .collect();
            let _ = writeln!(
                text,
                "    {name:<20} {:>11} {:>11} {:>11} {:>11} {:>11} {:>11} {:>11}",
                c[0], c[1], c[2], c[3], c[4], c[5], c[6]
            );
            entry.insert(name, json);
        }
        out.insert(
            calibration_name(cal).replace(['-', ' '], "_"),
            serde_json::Value::Object(entry),
        );
    }
    let _ = writeln!(
        text,
        "  (one simulated run of the design at the spot level, seed {}; docs/uncertainty.md)",
        d.seed
    );
    if json {
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        print!("{text}");
    }
    Ok(())
}
