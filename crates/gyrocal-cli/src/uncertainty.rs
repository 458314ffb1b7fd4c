//! `gyrocal uncertainty`: the paper's error analysis beside a full propagation, the
//! Cramér-Rao bound and Monte Carlo, over a range of attitudes; with `--gyro GRADE`, a rig
//! design's predicted gyro uncertainty and its budget ([`crate::gyro_design`]).

use anyhow::{Context, Result, bail};
use gyrocal_core::attitude::BeamGeometry;
use gyrocal_core::uncertainty::{AngleStd, PoseAnalysis, StudyConfig, analyse_pose};
use gyrocal_output::write_atomic;
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, StandardNormal};
use std::fmt::Write as _;
use std::path::PathBuf;

const DEG: f64 = std::f64::consts::PI / 180.0;
const ARCSEC: f64 = DEG / 3600.0;

/// Options of `uncertainty`; the defaults are the paper's.
#[derive(Debug, clap::Args)]
#[command(mut_arg("force", |a| a.help("Replace the CSV file if it exists")))]
#[command(mut_arg("json", |a| a.help("Print JSON instead of tables")))]
pub struct Args {
    /// Standard deviation of each spot coordinate (mm).
    #[arg(long, default_value_t = 0.1)]
    pub sigma_mm: f64,
    /// Beam A's angle from the body x axis (deg).
    #[arg(long, default_value_t = 5.0, allow_hyphen_values = true)]
    pub alpha_deg: f64,
    /// Beam B's angle from the body x axis (deg).
    #[arg(long, default_value_t = -5.0, allow_hyphen_values = true)]
    pub beta_deg: f64,
    /// Yaw range: from -YAW to +YAW (deg).
    #[arg(long, default_value_t = 45.0)]
    pub yaw_deg: f64,
    /// Pitch range: from -PITCH to +PITCH (deg).
    #[arg(long, default_value_t = 30.0)]
    pub pitch_deg: f64,
    /// Roll range: from -ROLL to +ROLL (deg).
    #[arg(long, default_value_t = 40.0)]
    pub roll_deg: f64,
    /// Distance between the screens (mm).
    #[arg(long, default_value_t = 7000.0)]
    pub screen_distance_mm: f64,
    /// Beam length |L| held fixed by the paper's treatment (mm); default the screen distance.
    #[arg(long)]
    pub paper_length_mm: Option<f64>,
    /// Separation of the two beams along the body z axis (mm).
    #[arg(long, default_value_t = 0.0)]
    pub separation_mm: f64,
    /// Grid points per angle (the range's ends included).
    #[arg(long, default_value_t = 5)]
    pub grid: usize,
    /// Monte Carlo trials per pose (0 to skip).
    #[arg(long, default_value_t = 2000)]
    pub trials: usize,
    /// Seed of the Monte Carlo.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Write the whole map over the grid as CSV (arcsec).
    #[arg(long)]
    pub csv: Option<PathBuf>,
    /// Predict a gyro calibration's uncertainty instead, for a gyro of this grade: a simulated
    /// run of the design (the rig, its survey, the motion's ranges above, --seconds,
    /// --rate-hz) with the uncertainty budget, each camera on its own and self-calibrated.
    #[arg(long, value_parser = ["consumer", "tactical", "navigation"])]
    pub gyro: Option<String>,
    /// With --gyro: the rig file (its cameras' `calibration` files give their models); default
    /// the paper's rig.
    #[arg(long, requires = "gyro")]
    pub rig: Option<PathBuf>,
    /// With --gyro: the markers' survey standard deviation per coordinate (mm); default the rig
    /// file's `marker_sigma_mm`.
    #[arg(long, requires = "gyro")]
    pub survey_mm: Option<f64>,
    /// With --gyro: the marker centroids' pixel noise (px).
    #[arg(long, default_value_t = 0.02, requires = "gyro")]
    pub marker_pixel_px: f64,
    /// With --gyro: the beam angles' measurement standard deviation (rad); default the rig
    /// file's, else 2e-5.
    #[arg(long, requires = "gyro")]
    pub beam_sigma_rad: Option<f64>,
    /// With --gyro: the record's length (s).
    #[arg(long, default_value_t = 60.0, requires = "gyro")]
    pub seconds: f64,
    /// With --gyro: the cameras' frame rate (Hz).
    #[arg(long, default_value_t = 50.0, requires = "gyro")]
    pub rate_hz: f64,
    #[command(flatten)]
    pub replace: crate::flags::Force,
    #[command(flatten)]
    pub print: crate::flags::Json,
}

const ROWS: [&str; 6] = [
    "(a) paper, eqs. (35)-(36), |L| fixed",
    "(b) paper's estimator, full first order",
    "(c) Cramer-Rao bound, screens unknown",
    "(c) Cramer-Rao bound, screens known",
    "(d) Monte Carlo, paper's estimator (RMS)",
    "(d) Monte Carlo, optimal estimator (RMS)",
];
const KEYS: [&str; 6] = [
    "paper_partial",
    "paper_first_order",
    "crb_screens_unknown",
    "crb_screens_known",
    "mc_paper",
    "mc_optimal",
];

fn columns(a: &PoseAnalysis) -> [Option<AngleStd>; 6] {
    [
        Some(a.paper_partial),
        Some(a.paper_first_order),
        Some(a.crb_screens_unknown),
        Some(a.crb_screens_known),
        a.monte_carlo.map(|m| m.paper),
        a.monte_carlo.map(|m| m.optimal),
    ]
}

pub fn run(args: &Args) -> Result<()> {
    if let Some(grade) = &args.gyro {
        return predict_gyro(args, grade);
    }
    for (name, v) in [
        ("--sigma-mm", args.sigma_mm),
        ("--screen-distance-mm", args.screen_distance_mm),
    ] {
        if !(v.is_finite() && v > 0.0) {
            bail!("{name} must be a positive number");
        }
    }
    for (name, v) in [
        ("--yaw-deg", args.yaw_deg),
        ("--pitch-deg", args.pitch_deg),
        ("--roll-deg", args.roll_deg),
    ] {
        if !(v.is_finite() && (0.0..90.0).contains(&v)) {
            bail!("{name} must be in [0, 90): the paper's estimator is defined only there");
        }
    }
    if args.grid < 2 && (args.yaw_deg > 0.0 || args.pitch_deg > 0.0 || args.roll_deg > 0.0) {
        bail!("--grid must be at least 2 to include the ends of the range");
    }
    let geometry =
        BeamGeometry::new(args.alpha_deg * DEG, args.beta_deg * DEG).context("beam angles")?;
    let config = StudyConfig {
        geometry,
        half_distance_mm: args.screen_distance_mm / 2.0,
        separation_mm: args.separation_mm,
        sigma_mm: args.sigma_mm,
        paper_length_mm: args.paper_length_mm.unwrap_or(args.screen_distance_mm),
    };
    let axis = |r: f64| -> Vec<f64> {
        let n = args.grid.max(1);
        if n == 1 {
            return vec![0.0];
        }
        (0..n)
            .map(|i| (-r + 2.0 * r * i as f64 / (n - 1) as f64) * DEG)
            .collect()
    };
    let (ys, ps, rs) = (
        axis(args.yaw_deg),
        axis(args.pitch_deg),
        axis(args.roll_deg),
    );
    let mut rng = StdRng::seed_from_u64(args.seed);
    let mut normal = move || -> f64 { StandardNormal.sample(&mut rng) };
    let mut grid = Vec::new();
    for &y in &ys {
        for &p in &ps {
            for &r in &rs {
                let a = analyse_pose(y, p, r, &config, args.trials, &mut normal).with_context(
                    || {
                        format!(
                            "at yaw {:.3}, pitch {:.3}, roll {:.3} deg",
                            y / DEG,
                            p / DEG,
                            r / DEG
                        )
                    },
                )?;
                grid.push(a);
            }
        }
    }
    // Maxima over the range, per method and angle.
    let mut max = [[f64::NAN; 3]; 6];
    for a in &grid {
        for (k, c) in columns(a).iter().enumerate() {
            if let Some(v) = c {
                for i in 0..3 {
                    if !(max[k][i] >= v[i]) {
                        max[k][i] = v[i];
                    }
                }
            }
        }
    }
    let centre_and_corners: Vec<&PoseAnalysis> = grid
        .iter()
        .filter(|a| {
            let at_end = |v: f64, r: f64| (v.abs() - r * DEG).abs() < 1e-9;
            let corner = at_end(a.pose[0], args.yaw_deg)
                && at_end(a.pose[1], args.pitch_deg)
                && at_end(a.pose[2], args.roll_deg);
            let centre = a.pose.iter().all(|v| v.abs() < 1e-12);
            corner || centre
        })
        .collect();
    if let Some(path) = &args.csv {
        write_atomic(path, csv(&grid).as_bytes(), args.replace.force)?;
    }
    if args.print.json {
        let pose_json = |a: &PoseAnalysis| {
            let mut m = serde_json::Map::new();
            m.insert(
                "pose_deg".into(),
                serde_json::json!(a.pose.map(|v| v / DEG)),
            );
            for (k, c) in columns(a).iter().enumerate() {
                m.insert(
                    format!("{}_arcsec", KEYS[k]),
                    serde_json::json!(c.map(|v| v.map(|x| x / ARCSEC))),
                );
            }
            serde_json::Value::Object(m)
        };
        let mut maxima = serde_json::Map::new();
        for k in 0..6 {
            maxima.insert(
                format!("{}_arcsec", KEYS[k]),
                serde_json::json!(max[k].map(|x| if x.is_nan() { None } else { Some(x / ARCSEC) })),
            );
        }
        let out = serde_json::json!({
            "sigma_mm": args.sigma_mm, "alpha_deg": args.alpha_deg, "beta_deg": args.beta_deg,
            "range_deg": [args.yaw_deg, args.pitch_deg, args.roll_deg], "grid": args.grid, "trials": args.trials,
            "max": maxima,
            "centre_and_corners": centre_and_corners.iter().map(|a| pose_json(a)).collect::<Vec<_>>(),
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }
    let mut s = String::new();
    let _ = writeln!(
        s,
        "Attitude uncertainty: screens {} mm apart, beams at {} and {} deg, spot sigma {} mm per coordinate",
        args.screen_distance_mm, args.alpha_deg, args.beta_deg, args.sigma_mm
    );
    let _ = writeln!(
        s,
        "Range: yaw +-{}, pitch +-{}, roll +-{} deg; {} poses; Monte Carlo {} trials per pose (seed {})\n",
        args.yaw_deg,
        args.pitch_deg,
        args.roll_deg,
        grid.len(),
        args.trials,
        args.seed
    );
    let _ = writeln!(
        s,
        "{:<44} {:>8} {:>8} {:>8}",
        "largest standard deviation (arcsec)", "yaw", "pitch", "roll"
    );
    for k in 0..6 {
        if max[k][0].is_nan() {
            continue;
        }
        let _ = writeln!(
            s,
            "{:<44} {:>8.2} {:>8.2} {:>8.2}",
            ROWS[k],
            max[k][0] / ARCSEC,
            max[k][1] / ARCSEC,
            max[k][2] / ARCSEC
        );
    }
    let _ = writeln!(
        s,
        "\nAt the centre and the corners of the range (arcsec, yaw / pitch / roll):"
    );
    let _ = write!(s, "{:<20}", "pose (deg)");
    for h in [
        "(a) paper",
        "(b) first order",
        "(c) CRB",
        "(c) CRB screens",
        "(d) MC paper",
        "(d) MC optimal",
    ] {
        let _ = write!(s, " {h:>20}");
    }
    let _ = writeln!(s);
    for a in centre_and_corners {
        let _ = write!(
            s,
            "{:<20}",
            format!(
                "{:+.0} {:+.0} {:+.0}",
                a.pose[0] / DEG,
                a.pose[1] / DEG,
                a.pose[2] / DEG
            )
        );
        for c in columns(a) {
            let cell = c
                .map(|v| {
                    format!(
                        "{:.1}/{:.1}/{:.1}",
                        v[0] / ARCSEC,
                        v[1] / ARCSEC,
                        v[2] / ARCSEC
                    )
                })
                .unwrap_or_else(|| "-".into());
            let _ = write!(s, " {cell:>20}");
        }
        let _ = writeln!(s);
    }
    let _ = writeln!(
        s,
        "\n(a) is the paper's section 4: eq. (34) differentiated in the coordinates of its numerators only, |L| = {} mm.\n\
         (b) propagates all twelve spot coordinates through the paper's estimator at each pose's real beam lengths.\n\
         (c) is the best any unbiased estimator can do with these spots; the optimal estimator reaches it.",
        config.paper_length_mm
    );
    if let Some(path) = &args.csv {
        let _ = writeln!(s, "map written to {}", path.display());
    }
    print!("{s}");
    Ok(())
}

fn csv(grid: &[PoseAnalysis]) -> String {
    let mut s = String::from("yaw_deg,pitch_deg,roll_deg");
    for k in KEYS {
        for a in ["yaw", "pitch", "roll"] {
            let _ = write!(s, ",{k}_{a}_arcsec");
        }
    }
    s.push('\n');
    for a in grid {
        let _ = write!(
            s,
            "{},{},{}",
            a.pose[0] / DEG,
            a.pose[1] / DEG,
            a.pose[2] / DEG
        );
        for c in columns(a) {
            for i in 0..3 {
                match c {
                    Some(v) => {
                        let _ = write!(s, ",{:.6}", v[i] / ARCSEC);
                    }
                    None => s.push(','),
                }
            }
        }
        s.push('\n');
    }
    s
}

fn predict_gyro(args: &Args, grade: &str) -> Result<()> {
    let grade = match grade {
        "consumer" => gyrocal_sim::GyroGrade::Consumer,
        "navigation" => gyrocal_sim::GyroGrade::Navigation,
        _ => gyrocal_sim::GyroGrade::Tactical,
    };
    let rig = match &args.rig {
        Some(p) => gyrocal_io::files::rig::Rig::read(p)?,
        None => gyrocal_io::files::rig::Rig::paper(),
    };
    let survey = match args.survey_mm.or(rig.marker_sigma_mm) {
        Some(s) if s.is_finite() && s >= 0.0 => s,
        Some(s) => bail!("--survey-mm {s}: must be zero or positive"),
        None => bail!(
            "the rig gives no marker_sigma_mm: pass --survey-mm (the survey's standard deviation, mm)"
        ),
    };
    let [sa, sb] = rig.beams.angle_sigmas();
    let beam = args.beam_sigma_rad.unwrap_or(if sa > 0.0 || sb > 0.0 {
        sa.max(sb)
    } else {
        2e-5
    });
    for (name, v) in [
        ("--marker-pixel-px", args.marker_pixel_px),
        ("--beam-sigma-rad", beam),
    ] {
        if !(v.is_finite() && v > 0.0) {
            bail!("{name} must be a positive number");
        }
    }
    let design = crate::gyro_design::Design {
        grade,
        rig,
        errors: gyrocal_sim::reference_run::ReferenceErrors {
            survey_sigma_mm: survey,
            marker_pixel_sigma_px: args.marker_pixel_px,
            beam_sigma_rad: beam,
        },
        seconds: args.seconds,
        rate_hz: args.rate_hz,
        amplitudes_deg: [args.yaw_deg, args.pitch_deg, args.roll_deg],
        seed: args.seed,
    };
    crate::gyro_design::predict(&design, args.print.json)
}
