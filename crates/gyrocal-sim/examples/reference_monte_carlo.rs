//! The Monte Carlo of the uncertainty budget (`docs/uncertainty.md`): at each marker survey
//! error, runs that redraw the survey, the marker pixels' noise, the beams' angles and the
//! attitude's noise, calibrate the cameras afresh, fit the gyro and make its budget; printed
//! as a Markdown table. `scripts/reference_monte_carlo.sh` runs it.
//!
//! ```text
//! cargo run --release -p gyrocal-sim --example reference_monte_carlo -- \
//!     --runs 50 --seconds 60 --rate-hz 50 --survey-mm 0,0.1,0.3
//! ```

use gyrocal_core::gyro::GyroFitOptions;
use gyrocal_io::files::rig::Rig;
use gyrocal_sim::reference_run::{Coverage, ReferenceErrors, coverage, reference_run};
use gyrocal_sim::{Compression, GyroGrade, GyroOptions, SimOptions};
use rayon::prelude::*;
use std::process::ExitCode;

struct Args {
    runs: u64,
    seconds: f64,
    rate_hz: f64,
    survey_mm: Vec<f64>,
    pixel_px: f64,
    beam_rad: f64,
    grade: GyroGrade,
    first_seed: u64,
}

fn parse() -> Result<Args, String> {
    let mut a = Args {
        runs: 20,
        seconds: 60.0,
        rate_hz: 50.0,
        survey_mm: vec![0.0, 0.1, 0.3],
        pixel_px: 0.02,
        beam_rad: 2e-5,
        grade: GyroGrade::Tactical,
        first_seed: 1,
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut value = || it.next().ok_or_else(|| format!("{flag} needs a value"));
        let num = |v: String| v.parse::<f64>().map_err(|e| format!("{flag} {v}: {e}"));
        match flag.as_str() {
            "--runs" => a.runs = num(value()?)? as u64,
            "--seconds" => a.seconds = num(value()?)?,
            "--rate-hz" => a.rate_hz = num(value()?)?,
            "--survey-mm" => {
                a.survey_mm = value()?
                    .split(',')
                    .map(|s| num(s.to_owned()))
                    .collect::<Result<_, _>>()?
            }
            "--marker-pixel-px" => a.pixel_px = num(value()?)?,
            "--beam-sigma-rad" => a.beam_rad = num(value()?)?,
            "--first-seed" => a.first_seed = num(value()?)? as u64,
            "--grade" => {
                a.grade = match value()?.as_str() {
                    "consumer" => GyroGrade::Consumer,
                    "tactical" => GyroGrade::Tactical,
                    "navigation" => GyroGrade::Navigation,
                    g => return Err(format!("--grade {g}: consumer, tactical or navigation")),
                }
            }
            "-h" | "--help" => {
                return Err(
                    "options: --runs N --seconds S --rate-hz F --survey-mm A,B,.. \
                            --marker-pixel-px P --beam-sigma-rad R --grade G --first-seed K"
                        .into(),
                );
            }
            f => return Err(format!("unknown option {f} (--help lists them)")),
        }
    }
    Ok(a)
}

fn row(survey: f64, c: &Coverage) -> String {
    format!(
        "| {survey} | {} | {:.2} | {:.1} % | {:.2} | {:.1} % | {:.2} | {:.2} | {:.2} | {:.2} | {:.3} | {:.3} |",
        c.runs,
        c.mean_nse_total,
        100.0 * c.within_3_total,
        c.worst_z_total,
        100.0 * c.within_3_statistical,
        c.mean_nse_statistical,
        c.scale_factor_rms_ppm,
        c.scale_factor_std_total_ppm,
        c.scale_factor_std_statistical_ppm,
        c.misalignment_rms_arcsec,
        c.misalignment_std_total_arcsec,
    )
}

fn main() -> ExitCode {
    let a = match parse() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("reference_monte_carlo: {e}");
            return ExitCode::FAILURE;
        }
    };
    let rig = Rig::paper();
    println!(
        "{} runs per row, {} s at {} Hz, {} gyro, marker pixels {} px, beam angles {} rad",
        a.runs,
        a.seconds,
        a.rate_hz,
        a.grade.name(),
        a.pixel_px,
        a.beam_rad
    );
    println!();
    println!(
        "| survey (mm) | runs | mean NSE, total (22 expected) | within 3 sigma, total | worst z | within 3 sigma, statistical | mean NSE, statistical | scale-factor error RMS (ppm) | its total std (ppm) | its statistical std (ppm) | misalignment error RMS (\") | its total std (\") |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|");
    let mut failed = false;
    for &survey in &a.survey_mm {
        let errors = ReferenceErrors {
            survey_sigma_mm: survey,
            marker_pixel_sigma_px: a.pixel_px,
            beam_sigma_rad: a.beam_rad,
        };
        let results: Vec<_> = (a.first_seed..a.first_seed + a.runs)
            .into_par_iter()
            .map(|seed| {
                let options = SimOptions {
                    seed,
                    duration_s: a.seconds,
                    rate_hz: a.rate_hz,
                    frames_per_marker: 0,
                    compression: Compression::None,
                    gyro: Some(GyroOptions::preset_drawn(a.grade, seed)),
                    ..SimOptions::default()
                };
                reference_run(&rig, &options, &errors, &GyroFitOptions::default(), seed)
                    .map_err(|e| format!("seed {seed}: {e}"))
            })
            .collect();
        let mut runs = Vec::new();
        for r in results {
            match r {
                Ok(r) => runs.push(r),
                Err(e) => {
                    eprintln!("survey {survey} mm: {e}");
                    failed = true;
                }
            }
        }
        println!("{}", row(survey, &coverage(&runs)));
    }
    if failed {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    }
}
