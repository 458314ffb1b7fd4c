//! `gyrocal calibrate-gyro`: the gyro's error model from a recording, against the attitude
//! computed from its images (or read from an attitude result).

use anyhow::{Context, Result, bail};
use gyrocal_core::gyro::{AttitudeSample, GyroFitOptions, GyroModel, Terms};
use gyrocal_io::budget::FrameBlobs;
use gyrocal_io::files::rig::Rig;
use gyrocal_io::gyro::{
    GyroResult, attitude_sample, fit_gyro, read_attitude, read_frame_blobs, read_gyro,
};
use gyrocal_io::pipeline::{PipelineOptions, process_recording};
use gyrocal_io::self_calibration::{ADJUSTMENT_FILE, read_adjustment_reference};
use gyrocal_output::write_atomic;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};

/// Options of `calibrate-gyro`.
#[derive(Debug, clap::Args)]
#[command(mut_arg("force", |a| a.help("Replace an existing report (and plots)")))]
#[command(mut_arg("json", |a| a.help("Print the report as JSON")))]
#[command(mut_arg("cameras", |a| a.help("Directory of camera files `<camera id>.json` (one written by `calibrate-rig` or `run` also holds rig-adjustment.json: the budget is then the self-calibration's); default the rig's calibration files")))]
pub struct Args {
    /// Rig file (TOML, docs/rig.md): cameras, topics (`topics.gyro`).
    pub rig: PathBuf,
    /// Recording (MCAP) with the gyro's `sensor_msgs/msg/Imu` topic (and the cameras' images
    /// unless --attitude is given).
    pub recording: PathBuf,
    /// An attitude result (`gyrocal attitude`'s MCAP) instead of computing the attitude.
    #[arg(long)]
    pub attitude: Option<PathBuf>,
    #[command(flatten)]
    pub cameras: crate::flags::CamerasDir,
    #[command(flatten)]
    pub model: GyroModelArgs,
    /// Write the report (JSON) here.
    #[arg(short, long)]
    pub output: Option<PathBuf>,
    /// Write the plots `allan.png` (Allan deviation of the residuals) and `residuals.png`
    /// (residuals over time) into this directory (created if missing).
    #[arg(long, value_name = "DIR")]
    pub plots: Option<PathBuf>,
    #[command(flatten)]
    pub replace: crate::flags::Force,
    #[command(flatten)]
    pub print: crate::flags::Json,
    #[command(flatten)]
    pub progress: crate::flags::Quiet,
}

/// The gyro model's options, shared by `calibrate-gyro` and `run`.
#[derive(Debug, clap::Args)]
pub struct GyroModelArgs {
    /// Terms to estimate, among K, bias, G, time_offset, bias_rate, bias_quadratic,
    /// asymmetry, nonlinearity, G2 (default the first four: the drift terms are for recordings
    /// long enough to show a drift; asymmetry, nonlinearity and G2 are the IEEE rate model's
    /// further terms, docs/gyro.md says which a free swing resolves).
    #[arg(long, value_delimiter = ',')]
    pub terms: Option<Vec<String>>,
    /// The clock offset's initial value (s, added to the gyro's timestamps to put them on the
    /// camera's clock): the centre of a bounded search, or the value if time_offset is not
    /// estimated.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub time_offset_s: f64,
    /// Search the clock offset only within +- this of its initial value (s); by default every
    /// offset at which the gyro and the attitude overlap by a quarter of the shorter is
    /// searched (bound it when a periodic motion makes the offset ambiguous).
    #[arg(long, allow_hyphen_values = true)]
    pub max_time_offset_s: Option<f64>,
    /// The gyro's angle random walk (deg/sqrt(h)) from its datasheet, instead of estimating
    /// the rate noise from the residuals: needed when the attitude's noise hides it (a
    /// navigation-grade gyro), or the reported uncertainties come out too small.
    #[arg(long, value_name = "DEG_PER_SQRT_H")]
    pub arw: Option<f64>,
    /// Gyro samples with a component of this magnitude or more are saturated (raw units).
    #[arg(long)]
    pub gyro_range: Option<f64>,
}

impl GyroModelArgs {
    /// The fit's options: the terms (the static model by default) and the rate noise. Checked
    /// before any work starts, so that a typo does not cost a pipeline run.
    pub fn fit_options(&self) -> Result<GyroFitOptions> {
        let terms = match &self.terms {
            Some(t) => parse_terms(t)?,
            None => Terms::STATIC,
        };
        if !self.time_offset_s.is_finite() {
            bail!(
                "--time-offset-s is {}: it must be finite (s)",
                self.time_offset_s
            );
        }
        if let Some(m) = self.max_time_offset_s
            && !(m.is_finite() && m >= 0.0)
        {
            bail!("--max-time-offset-s is {m}: it must be finite and >= 0 (s)");
        }
        Ok(GyroFitOptions {
            terms,
            rate_noise_psd: rate_noise_psd(self.arw)?,
            max_time_offset_s: self.max_time_offset_s,
            initial: GyroModel {
                time_offset_s: self.time_offset_s,
                ..GyroModel::IDEAL
            },
            ..GyroFitOptions::default()
        })
    }
}

/// The rate-noise PSD (rad^2/s) of an angle random walk given in deg/sqrt(h).
pub fn rate_noise_psd(arw_deg_sqrt_h: Option<f64>) -> Result<Option<f64>> {
    match arw_deg_sqrt_h {
        None => Ok(None),
        Some(a) if a.is_finite() && a >= 0.0 => {
            let n = a.to_radians() / 60.0;
            Ok(Some(n * n))
        }
        Some(a) => bail!("--arw {a}: the angle random walk must be finite and >= 0 (deg/sqrt(h))"),
    }
}

/// Parses term names.
pub fn parse_terms(names: &[String]) -> Result<Terms> {
    let mut t = Terms::NONE;
    for n in names {
        if !t.set(n.trim()) {
            bail!(
                "unknown term `{}`: the terms are {}",
                n.trim(),
                Terms::NAMES.join(", ")
            );
        }
    }
    Ok(t)
}

/// The attitude samples of a recording, computed by the pipeline with `cameras` and the
/// pipeline's `options`; the epoch is the first posed frame's stamp.
pub fn attitude_from_recording(
    rig: &Rig,
    cameras: &[gyrocal_core::camera::Camera],
    recording: &Path,
    options: &PipelineOptions,
    quiet: bool,
) -> Result<(Vec<AttitudeSample>, i128, Vec<FrameBlobs>)> {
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
    let mut frames = Vec::new();
    let mut t0 = None;
    process_recording(
        rig,
        cameras,
        recording,
        options,
        &mut |r| {
            if r.result.is_ok() {
                let t = *t0.get_or_insert(r.stamp_ns);
                samples.extend(attitude_sample(r, t));
                frames.push(FrameBlobs {
                    stamp_ns: r.stamp_ns,
                    blobs: r.blobs.clone(),
                });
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
    Ok((samples, t0, frames))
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
        && !args.replace.force
        && o.exists()
    {
        bail!("{} already exists; pass --force to replace it", o.display());
    }
    if let Some(dir) = &args.plots {
        gyrocal_plot::check_plot_paths(dir, args.replace.force)?;
    }
    let options = args.model.fit_options()?;
    let files =
        crate::attitude::load_camera_files(&rig, Some(&args.rig), args.cameras.cameras.as_deref());
    // Cameras from `calibrate-rig` or `run`: their self-calibration's joint covariance is the
    // budget's reference, and its adjusted beams measure the attitude, as in that run.
    let adjusted = match (&args.cameras.cameras, &files) {
        (Some(dir), Ok(files)) if dir.join(ADJUSTMENT_FILE).is_file() => {
            let path = dir.join(ADJUSTMENT_FILE);
            let reference = read_adjustment_reference(&path, &rig)?;
            for ((rc, file), camera) in rig.cameras.iter().zip(files).zip(&reference.cameras) {
                // Both files hold the camera's numbers exactly (JSON round trips f64).
                if file.camera != *camera {
                    bail!(
                        "camera {}: {} is not the camera of {}: they come from different runs \
                         (give --cameras a directory written by one `gyrocal calibrate-rig` \
                         or `gyrocal run`)",
                        rc.id,
                        dir.join(format!("{}.json", rc.id)).display(),
                        path.display()
                    );
                }
            }
            Some(reference)
        }
        _ => None,
    };
    let mut pipeline = PipelineOptions::for_rig(&rig);
    if let Some(r) = &adjusted {
        pipeline.association.attitude.geometry = r.beams;
    }
    let (att, t0, frames) = match &args.attitude {
        Some(p) => {
            let (att, t0) = read_attitude(p).with_context(|| format!("reading {}", p.display()))?;
            let frames = read_frame_blobs(p, &rig.camera_ids())
                .with_context(|| format!("reading {}", p.display()))?;
            (att, t0, frames)
        }
        None => {
            let cameras: Vec<_> = match &files {
                Ok(f) => f.iter().map(|f| f.camera).collect(),
                Err(e) => bail!("{e:#}"),
            };
            attitude_from_recording(
                &rig,
                &cameras,
                &args.recording,
                &pipeline,
                args.progress.quiet || args.print.json,
            )?
        }
    };
    let (gyro, stats) = read_gyro(&args.recording, &rig.topics.gyro, t0, args.model.gyro_range)
        .with_context(|| format!("reading the gyro of {}", args.recording.display()))?;
    let result = fit_gyro(&att, &gyro, stats, &options).context("calibrating the gyro")?;
    // The reference's errors, when its cameras' files are at hand.
    let result = match (&files, &adjusted) {
        (Ok(_), Some(reference)) => gyrocal_io::budget::with_budget_of(
            result, &gyro, &frames, t0, &rig, reference, &options,
        )
        .context("the uncertainty budget")?,
        (Ok(files), None) => gyrocal_io::budget::with_reference_budget(
            result, &gyro, &frames, t0, &rig, files, &options,
        )
        .context("the uncertainty budget")?,
        (Err(e), _) => {
            if !args.print.json {
                eprintln!(
                    "note: the reference's errors are not in the uncertainty ({e:#}); give \
                     --cameras DIR with the camera files"
                );
            }
            result
        }
    };
    let json = result.to_json();
    if let Some(o) = &args.output {
        write_atomic(
            o,
            serde_json::to_string_pretty(&json)?.as_bytes(),
            args.replace.force,
        )?;
    }
    let plots = match &args.plots {
        Some(dir) => Some(gyrocal_plot::write_gyro_plots(
            dir,
            &att,
            &gyro,
            &options,
            &result,
            args.replace.force,
        )?),
        None => None,
    };
    if args.print.json {
        println!("{}", serde_json::to_string_pretty(&json)?);
    } else {
        print_result(&result);
        if let Some(p) = &plots {
            print_plots(p);
        }
    }
    Ok(())
}

/// Names the plot files written (and says why the Allan plot is missing, if it is).
pub fn print_plots(p: &gyrocal_plot::WrittenPlots) {
    match &p.allan {
        Some(a) => println!(
            "  plots: {} (Allan deviation), {} (residuals over time)",
            a.display(),
            p.residuals.display()
        ),
        None => println!(
            "  plots: {} (residuals over time); no Allan deviation plot: the record is too short for one",
            p.residuals.display()
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn term_names_parse_and_an_unknown_one_lists_the_terms() {
        let names = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        let t = parse_terms(&names(&["K", " bias", "bias_rate"])).unwrap();
        assert!(t.k && t.bias && t.bias_rate && !t.bias_quadratic && !t.g_sensitivity);
        let all = parse_terms(&names(&Terms::NAMES)).unwrap();
        assert_eq!(all, Terms::ALL);
        let e = parse_terms(&names(&["K", "drift"]))
            .unwrap_err()
            .to_string();
        assert!(e.contains("`drift`") && e.contains("bias_quadratic"), "{e}");
    }

    #[test]
    fn an_angle_random_walk_becomes_the_rate_noise_psd() {
        // 0.05 deg/sqrt(h) = 1.454e-5 rad/sqrt(s).
        let q = rate_noise_psd(Some(0.05)).unwrap().unwrap();
        assert!((q.sqrt() / 1.454_441e-5 - 1.0).abs() < 1e-6, "{q:e}");
        assert_eq!(rate_noise_psd(None).unwrap(), None);
        assert!(rate_noise_psd(Some(f64::NAN)).is_err());
        assert!(
            rate_noise_psd(Some(-1.0))
                .unwrap_err()
                .to_string()
                .contains("--arw")
        );
    }
}
