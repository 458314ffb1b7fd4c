//! `gyrocal calibrate-gyro`: the gyro's error model from a recording, against the attitude
//! computed from its images (or read from an attitude result).

use anyhow::{Context, Result, bail};
use gyrocal_core::gyro::{AttitudeSample, GyroFitOptions, Terms};
use gyrocal_io::gyro::{GyroResult, attitude_sample, fit_gyro, read_attitude, read_gyro};
use gyrocal_io::pipeline::{PipelineOptions, process_recording};
use gyrocal_io::rig::Rig;
use gyrocal_io::write_atomic;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};

/// Options of `calibrate-gyro`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Rig file (TOML, docs/rig.md): cameras, topics (`topics.gyro`).
    pub rig: PathBuf,
    /// Recording (MCAP) with the gyro's `sensor_msgs/msg/Imu` topic (and the cameras' images
    /// unless --attitude is given).
    pub recording: PathBuf,
    /// An attitude result (`gyrocal attitude`'s MCAP) instead of computing the attitude.
    #[arg(long)]
    pub attitude: Option<PathBuf>,
    /// Directory of camera files `<camera id>.json`; default the rig's calibration files.
    #[arg(long)]
    pub cameras: Option<PathBuf>,
    /// Terms to estimate, among K, bias, G, time_offset (default all).
    #[arg(long, value_delimiter = ',')]
    pub terms: Option<Vec<String>>,
    /// Gyro samples with a component of this magnitude or more are saturated (raw units).
    #[arg(long)]
    pub gyro_range: Option<f64>,
    /// Search the clock offset within +- this (s).
    #[arg(long, default_value_t = 0.5)]
    pub max_time_offset_s: f64,
    /// Write the report (JSON) here.
    #[arg(short, long)]
    pub output: Option<PathBuf>,
    /// Replace an existing report.
    #[arg(long)]
    pub force: bool,
    /// Print the report as JSON.
    #[arg(long)]
    pub json: bool,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// Parses term names.
pub fn parse_terms(names: &[String]) -> Result<Terms> {
    let mut t = Terms {
        k: false,
        bias: false,
        g_sensitivity: false,
        time_offset: false,
    };
    for n in names {
        match n.trim() {
            "K" => t.k = true,
            "bias" => t.bias = true,
            "G" => t.g_sensitivity = true,
            "time_offset" => t.time_offset = true,
            other => bail!("unknown term `{other}`: give K, bias, G or time_offset"),
        }
    }
    Ok(t)
}

/// The attitude samples of a recording, computed by the pipeline with `cameras`; the epoch is
/// the first posed frame's stamp.
pub fn attitude_from_recording(
    rig: &Rig,
    cameras: &[gyrocal_core::camera::Camera],
    recording: &Path,
    quiet: bool,
) -> Result<(Vec<AttitudeSample>, i128)> {
    let bar = if quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(1000)
    };
    bar.set_style(
        ProgressStyle::with_template("attitude {bar:40} {percent:>3}% ({elapsed_precise})")
            .expect("a valid template"),
    );
    let mut samples = Vec::new();
    let mut t0 = None;
    process_recording(
        rig,
        cameras,
        recording,
        &PipelineOptions::for_rig(rig),
        &mut |r| {
            if r.result.is_ok() {
                let t = *t0.get_or_insert(r.stamp_ns);
                samples.extend(attitude_sample(r, t));
            }
            Ok(())
        },
        &mut |p| bar.set_position((p.fraction * 1000.0) as u64),
    )
    .with_context(|| format!("computing the attitude from {}", recording.display()))?;
    bar.finish_and_clear();
    let Some(t0) = t0 else {
        bail!("no frame of {} gave a pose", recording.display());
    };
    Ok((samples, t0))
}

/// Prints the result as text.
pub fn print_result(r: &GyroResult) {
    print!("{}", r.report.text());
    println!(
        "  gyro: {} samples ({} saturated or invalid, {} out of order), median interval {:.3} ms",
        r.stats.samples,
        r.stats.invalid,
        r.stats.out_of_order,
        r.stats.median_interval_s * 1e3
    );
    if let Some(a) = &r.allan {
        let show = |v: &Option<gyrocal_io::gyro::NoiseValue>, d: usize| {
            v.map_or("-".to_owned(), |v| {
                format!("{:.*} ({:.*}..{:.*})", d, v.value, d, v.lower, d, v.upper)
            })
        };
        println!(
            "  Allan deviation of the residuals ({} averaging times, {:.3} s to {:.1} s):",
            a.taus_s.len(),
            a.taus_s.first().copied().unwrap_or(0.0),
            a.taus_s.last().copied().unwrap_or(0.0)
        );
        for (i, axis) in ["x", "y", "z"].iter().enumerate() {
            let bi = &a.bias_instability_deg_h[i];
            println!(
                "    {axis}: ARW {} deg/sqrt(h), bias instability {} {:.4} deg/h, RRW {} deg/h/sqrt(h), white angle {} arcsec",
                show(&a.angle_random_walk_deg_sqrt_h[i], 4),
                if a.bias_instability_seen[i] { "" } else { "<=" },
                bi.value,
                show(&a.rate_random_walk_deg_h_sqrt_h[i], 3),
                show(&a.white_angle_arcsec[i], 2),
            );
        }
    }
    if let Some((a, b)) = r.holdout_arcsec {
        println!(
            "  hold-out: fitted on the first 70 %, residual {a:.3} arcsec RMS there and {b:.3} on the rest"
        );
    }
}

pub fn run(args: &Args) -> Result<()> {
    let rig = Rig::read(&args.rig)?;
    if let Some(o) = &args.output
        && !args.force
        && o.exists()
    {
        bail!("{} already exists; pass --force to replace it", o.display());
    }
    let terms = match &args.terms {
        Some(t) => parse_terms(t)?,
        None => Terms::ALL,
    };
    let (att, t0) = match &args.attitude {
        Some(p) => read_attitude(p).with_context(|| format!("reading {}", p.display()))?,
        None => {
            let cameras = crate::attitude::load_cameras(&rig, args.cameras.as_deref())?;
            attitude_from_recording(&rig, &cameras, &args.recording, args.quiet || args.json)?
        }
    };
    let (gyro, stats) = read_gyro(&args.recording, &rig.topics.gyro, t0, args.gyro_range)
        .with_context(|| format!("reading the gyro of {}", args.recording.display()))?;
    let options = GyroFitOptions {
        terms,
        max_time_offset_s: args.max_time_offset_s,
        ..GyroFitOptions::default()
    };
    let result = fit_gyro(&att, &gyro, stats, &options).context("calibrating the gyro")?;
    let json = result.to_json();
    if let Some(o) = &args.output {
        write_atomic(
            o,
            serde_json::to_string_pretty(&json)?.as_bytes(),
            args.force,
        )?;
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&json)?);
    } else {
        print_result(&result);
    }
    Ok(())
}
