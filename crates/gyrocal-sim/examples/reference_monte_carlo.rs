//! The Monte Carlo of the uncertainty budget (`docs/uncertainty.md`): at each marker survey
//! error, runs that redraw the survey, the marker pixels' noise, the beams' angles and the
//! attitude's noise, calibrate the cameras afresh, fit the gyro and make its budget; printed
//! as a Markdown table. `scripts/reference_monte_carlo.sh` runs it.
//!
//! The attitude is measured at the spot level by default. With `--source rendered` every run
//! renders a recording (its calibration sequence and its spot frames, on the paper's rig binned
//! `--bin` times) and the production run (`gyrocal run`'s chain) calibrates the cameras from the
//! rendered markers, poses the frames from the rendered spots and fits the gyro: the check that
//! the spot-level study's coverage holds for the images themselves.
//!
//! ```text
//! cargo run --release -p gyrocal-sim --example reference_monte_carlo -- \
//!     --runs 50 --seconds 60 --rate-hz 50 --survey-mm 0,0.1,0.3
//! cargo run --release -p gyrocal-sim --example reference_monte_carlo -- \
//!     --source rendered --bin 2 --runs 8 --seconds 20 --survey-mm 0.3
//! ```

use gyrocal_core::gyro::GyroFitOptions;
use gyrocal_io::files::rig::Rig;
use gyrocal_sim::reference_run::{
    Calibration, Coverage, ReferenceErrors, ReferenceRun, coverage, reference_run,
    rendered_reference_run,
};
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
    calibrations: Vec<Calibration>,
    /// Render the images (on the rig binned this many times) instead of the spot level.
    rendered_bin: Option<u32>,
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
        calibrations: vec![Calibration::PerCamera, Calibration::SelfCalibrated],
        rendered_bin: None,
    };
    let mut rendered = false;
    let mut bin = 2;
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
            "--source" => {
                rendered = match value()?.as_str() {
                    "spot-level" => false,
                    "rendered" => true,
                    s => return Err(format!("--source {s}: spot-level or rendered")),
                }
            }
            "--bin" => bin = num(value()?)? as u32,
            "--calibration" => {
                a.calibrations = value()?
                    .split(',')
                    .map(|c| match c {
                        "per-camera" => Ok(Calibration::PerCamera),
                        "self" => Ok(Calibration::SelfCalibrated),
                        c => Err(format!("--calibration {c}: per-camera or self")),
                    })
                    .collect::<Result<_, _>>()?
            }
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
                            --marker-pixel-px P --beam-sigma-rad R --grade G --first-seed K \
                            --calibration per-camera,self --source spot-level|rendered --bin B"
                        .into(),
                );
            }
            f => return Err(format!("unknown option {f} (--help lists them)")),
        }
    }
    if rendered {
        if !(1..=8).contains(&bin) {
            return Err(format!("--bin {bin}: 1 to 8"));
        }
        a.rendered_bin = Some(bin);
    }
    Ok(a)
}

fn name(c: Calibration) -> &'static str {
    match c {
        Calibration::PerCamera => "per camera",
        Calibration::SelfCalibrated => "self-calibrated",
    }
}

fn row(survey: f64, cal: Calibration, c: &Coverage) -> String {
    format!(
        "| {survey} | {} | {} | {:.2} | {:.1} % | {:.2} | {:.1} % | {:.2} | {:.2} | {:.2} | {:.2} | {:.3} | {:.3} |",
        name(cal),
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

/// Mean squared error in total and statistical standard deviations, per parameter group: which
/// parameters a budget over- or under-covers.
fn by_group(runs: &[ReferenceRun]) -> Vec<(&'static str, usize, f64, f64)> {
    let group = |p: usize| match p {
        0 | 4 | 8 => "scale factor (K ii)",
        0..=8 => "misalignment (K ij)",
        9..=11 => "bias",
        12..=20 => "g-sensitivity",
        21 => "clock offset",
        _ => "bias drift",
    };
    let mut out: Vec<(&'static str, usize, f64, f64)> = Vec::new();
    for r in runs {
        for (k, &p) in r.free.iter().enumerate() {
            let e = r.errors[k];
            let (t, s) = (r.budget.std_total[p], r.budget.std_statistical[p]);
            let g = group(p);
            let i = match out.iter().position(|o| o.0 == g) {
                Some(i) => i,
                None => {
                    out.push((g, 0, 0.0, 0.0));
                    out.len() - 1
                }
            };
            out[i].1 += 1;
            out[i].2 += (e / t).powi(2);
            out[i].3 += (e / s).powi(2);
        }
    }
    for o in &mut out {
        o.2 /= o.1 as f64;
        o.3 /= o.1 as f64;
        o.1 /= runs.len().max(1);
    }
    out
}

/// The reference's NSE against its own covariance (median and mean over the runs) and the gyro's
/// NSE once the reference's true error, carried by the budget's sensitivity, is taken out.
fn reference_checks(runs: &[ReferenceRun]) -> (usize, f64, f64, f64) {
    let n = runs.len().max(1) as f64;
    let mut r: Vec<f64> = runs.iter().map(|r| r.nse_reference).collect();
    r.sort_by(f64::total_cmp);
    let median = r.get(r.len() / 2).copied().unwrap_or(f64::NAN);
    (
        runs.first().map_or(0, |r| r.reference_parameters),
        median,
        r.iter().sum::<f64>() / n,
        runs.iter().map(|r| r.nse_after_reference).sum::<f64>() / n,
    )
}

/// The scale factors' standard deviation (ppm, RMS over runs and axes): statistical, each
/// reference source (absent where no run has it), the reference's and the total.
fn by_source(runs: &[ReferenceRun]) -> Vec<Option<f64>> {
    let names = gyrocal_io::budget::REFERENCE_SOURCES;
    let mut sums = vec![(0.0, 0usize); names.len() + 3];
    for r in runs {
        for p in [0, 4, 8] {
            let mut add = |k: usize, v: f64| {
                sums[k].0 += (v * 1e6).powi(2);
                sums[k].1 += 1;
            };
            add(0, r.budget.std_statistical[p]);
            for s in &r.budget.sources {
                if let Some(k) = names.iter().position(|n| *n == s.name) {
                    add(1 + k, s.std[p]);
                }
            }
            add(names.len() + 1, r.budget.std_reference[p]);
            add(names.len() + 2, r.budget.std_total[p]);
        }
    }
    sums.iter()
        .map(|&(s, n)| (n > 0).then(|| (s / n as f64).sqrt()))
        .collect()
}

fn main() -> ExitCode {
    let a = match parse() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("reference_monte_carlo: {e}");
            return ExitCode::FAILURE;
        }
    };
    let rig = a.rendered_bin.map_or_else(Rig::paper, Rig::paper_binned);
    let pixels = match a.rendered_bin {
        Some(bin) => format!(
            "rendered images binned {bin} x {bin} (marker pixels as the detector finds them)"
        ),
        None => format!("spot level, marker pixels {} px", a.pixel_px),
    };
    println!(
        "{} runs per row, {} s at {} Hz, {} gyro, {pixels}, beam angles {} rad",
        a.runs,
        a.seconds,
        a.rate_hz,
        a.grade.name(),
        a.beam_rad
    );
    println!();
    println!(
        "| survey (mm) | reference | runs | mean NSE, total (22 expected) | within 3 sigma, total | worst z | within 3 sigma, statistical | mean NSE, statistical | scale-factor error RMS (ppm) | its total std (ppm) | its statistical std (ppm) | misalignment error RMS (\") | its total std (\") |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    let mut failed = false;
    let mut groups = Vec::new();
    let mut checks = Vec::new();
    let mut sources = Vec::new();
    for &survey in &a.survey_mm {
        for &cal in &a.calibrations {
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
                        frames_per_marker: u32::from(a.rendered_bin.is_some()),
                        compression: Compression::Lz4,
                        gyro: Some(GyroOptions::preset_drawn(a.grade, seed).without_rate_terms()),
                        ..SimOptions::default()
                    };
                    let fit = GyroFitOptions::default();
                    let run = if a.rendered_bin.is_some() {
                        tempfile::tempdir()
                            .map_err(|e| e.to_string())
                            .and_then(|dir| {
                                rendered_reference_run(&rig, &options, &errors, cal, &fit, dir.path())
                                    .map_err(|e| e.to_string())
                            })
                    } else {
                        reference_run(&rig, &options, &errors, cal, &fit, seed)
                            .map_err(|e| e.to_string())
                    };
                    if let Ok(r) = &run {
                        eprintln!(
                            "survey {survey} mm, {}, seed {seed}: NSE {:.2} total, {:.2} statistical, reference {:.1}, {} frames",
                            name(cal),
                            r.nse_total,
                            r.nse_statistical,
                            r.nse_reference,
                            r.frames_posed
                        );
                    }
                    run.map_err(|e| format!("seed {seed}: {e}"))
                })
                .collect();
            let mut runs = Vec::new();
            for r in results {
                match r {
                    Ok(r) => runs.push(r),
                    Err(e) => {
                        eprintln!("survey {survey} mm, {}: {e}", name(cal));
                        failed = true;
                    }
                }
            }
            println!("{}", row(survey, cal, &coverage(&runs)));
            groups.push((survey, cal, by_group(&runs)));
            checks.push((survey, cal, reference_checks(&runs)));
            sources.push((survey, cal, by_source(&runs)));
        }
    }
    println!();
    println!("The reference's own error and the sensitivity, checked apart:");
    println!();
    println!(
        "| survey (mm) | reference | reference parameters | reference NSE, median | its mean | gyro NSE with the reference's error taken out (statistical) |"
    );
    println!("|---|---|---|---|---|---|");
    for (survey, cal, (n, median, mean, after)) in &checks {
        println!(
            "| {survey} | {} | {n} | {median:.1} | {mean:.1} | {after:.2} |",
            name(*cal)
        );
    }
    println!();
    println!("The scale factors' standard deviation by source (ppm, RMS over the runs and axes):");
    println!();
    println!(
        "| survey (mm) | reference | statistical | camera calibration | marker survey | beam angles | spot frames | reference | total |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    for (survey, cal, v) in &sources {
        let cell = |x: &Option<f64>| x.map_or_else(|| "-".to_owned(), |x| format!("{x:.2}"));
        println!(
            "| {survey} | {} | {} |",
            name(*cal),
            v.iter().map(cell).collect::<Vec<_>>().join(" | ")
        );
    }
    println!();
    println!("Mean squared error in standard deviations, per parameter group (1 expected):");
    println!();
    println!("| survey (mm) | reference | group | parameters | total | statistical |");
    println!("|---|---|---|---|---|---|");
    for (survey, cal, rows) in &groups {
        for (group, n, t, s) in rows {
            println!(
                "| {survey} | {} | {group} | {n} | {t:.2} | {s:.2} |",
                name(*cal)
            );
        }
    }
    if failed {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    }
}
