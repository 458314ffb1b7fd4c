//! What the paper's free swing resolves of the rate model's further terms (`gyrocal-sim`'s test
//! `the_free_swing_resolves_the_rate_terms_it_claims` and example `rate_model_monte_carlo`):
//! spot-level runs of the binned paper rig with the simulator's gyro of a grade, its errors
//! (the asymmetry, nonlinearity and g-squared terms among them) drawn per run, fitted with the
//! static model, with the scale factors' asymmetry and nonlinearity added, and with the
//! g-squared term too.

use crate::pipeline::{options, rig};
use gyrocal_core::gyro::{
    G2_PRODUCT_NAMES, G2_PRODUCTS, GyroFit, GyroFitOptions, GyroModel, N_PARAMS, PARAMETER_NAMES,
    STANDARD_GRAVITY, Terms,
};
use gyrocal_io::gyro::{GyroReadStats, GyroReport, Value, check_gyro, fit_gyro};
use gyrocal_sim::spot_level::simulate_spot_level;
use gyrocal_sim::{GyroGrade, GyroOptions};

const DEG: f64 = std::f64::consts::PI / 180.0;
const DEG_H: f64 = DEG / 3600.0;

/// One further coefficient over the runs: its name and unit, the grade's typical size, and per
/// run the truth, the estimate and its standard deviation (report units).
#[derive(Debug, Clone, Default)]
pub struct Coefficient {
    /// What it is, with its unit.
    pub name: String,
    /// (truth, estimate, std) per run and axis.
    pub values: Vec<(f64, f64, f64)>,
}

impl Coefficient {
    /// The runs' mean standard deviation.
    pub fn mean_std(&self) -> f64 {
        self.values.iter().map(|v| v.2).sum::<f64>() / self.values.len().max(1) as f64
    }

    /// The RMS of the truth.
    pub fn rms_truth(&self) -> f64 {
        let n = self.values.len().max(1) as f64;
        (self.values.iter().map(|v| v.0 * v.0).sum::<f64>() / n).sqrt()
    }

    /// How many estimates are within 3 standard deviations of the truth.
    pub fn within3(&self) -> usize {
        self.values
            .iter()
            .filter(|v| (v.1 - v.0).abs() < 3.0 * v.2)
            .count()
    }

    /// How many truths exceed 3 standard deviations: resolved, told from zero.
    pub fn resolved(&self) -> usize {
        self.values.iter().filter(|v| v.0.abs() > 3.0 * v.2).count()
    }
}

/// What the runs showed with one set of terms estimated.
#[derive(Debug, Clone, Default)]
pub struct TermsResult {
    /// The terms' names.
    pub terms: String,
    /// Estimated parameters.
    pub parameters: usize,
    /// The further coefficients it estimates, by kind (asymmetry; quadratic and cubic
    /// nonlinearity; each g-squared product), their axes together.
    pub coefficients: Vec<Coefficient>,
    /// Every estimated parameter within 3 sigma of the truth, of how many.
    pub within3: (usize, usize),
    /// Mean NSE against the truth's own value of each estimated parameter.
    pub nse: f64,
    /// The worst |error| / std.
    pub worst: f64,
    /// Mean standard deviations of the scale factors (ppm) and biases (deg/h), per axis.
    pub scale_factor_std_ppm: [f64; 3],
    /// Biases (deg/h).
    pub bias_std_deg_h: [f64; 3],
    /// Parameters reported poorly separated, with the number of runs.
    pub poorly_separated: Vec<(&'static str, usize)>,
}

impl TermsResult {
    /// The coefficient whose name starts with `name`.
    pub fn coefficient(&self, name: &str) -> &Coefficient {
        self.coefficients
            .iter()
            .find(|c| c.name.starts_with(name))
            .unwrap_or_else(|| panic!("no {name} in {}", self.terms))
    }
}

/// What the runs showed.
#[derive(Debug, Clone, Default)]
pub struct RateModelStudy {
    /// Runs.
    pub runs: usize,
    /// The static model's fit, the asymmetry and nonlinearity added, and the g-squared term
    /// too.
    pub fits: Vec<TermsResult>,
    /// The motion's largest |rate| (deg/s) over the runs.
    pub max_rate_deg_s: f64,
    /// Largest |f_x|, |f_y| (g).
    pub max_tilt_g: f64,
}

/// The truth in the report's units: asymmetry `2 A / K` (ppm), nonlinearity `N / K` per deg/s
/// and (deg/s)^2 (ppm), g-squared `K^-1 D` (deg/h/g^2).
fn truth_values(t: &GyroModel) -> Vec<[f64; 3]> {
    let kinv = t.k.try_inverse().unwrap();
    let d = kinv * t.g_squared;
    let rel = |v: &nalgebra::Vector3<f64>, scale: f64| -> [f64; 3] {
        std::array::from_fn(|i| v[i] / t.k[(i, i)] * scale)
    };
    let mut out = vec![
        rel(&t.asymmetry, 2e6),
        rel(&t.nonlinearity_quadratic, 1e6 * DEG),
        rel(&t.nonlinearity_cubic, 1e6 * DEG * DEG),
    ];
    let per_g2 = STANDARD_GRAVITY * STANDARD_GRAVITY / DEG_H;
    for p in 0..G2_PRODUCTS {
        out.push(std::array::from_fn(|i| d[(i, p)] * per_g2));
    }
    out
}

/// The fit's further coefficients in the same order and units (`None` where not estimated).
fn fitted_values(r: &GyroReport) -> Vec<Option<[Value; 3]>> {
    let n = r.scale_factor_nonlinearity.as_ref();
    let mut out = vec![
        r.scale_factor_asymmetry_ppm,
        n.map(|n| n.quadratic_ppm_per_deg_s),
        n.map(|n| n.cubic_ppm_per_deg_s2),
    ];
    for p in 0..G2_PRODUCTS {
        out.push(
            r.g_squared_deg_h_g2
                .map(|d| std::array::from_fn(|i| d[i][p])),
        );
    }
    out
}

/// The term sets fitted: the static model, with the asymmetry and nonlinearity, and with the
/// g-squared term too.
fn term_sets() -> [(&'static str, Terms); 3] {
    let rate = Terms {
        asymmetry: true,
        nonlinearity: true,
        ..Terms::STATIC
    };
    [
        ("static (K, bias, G, clock offset)", Terms::STATIC),
        ("static + asymmetry + nonlinearity", rate),
        (
            "static + asymmetry + nonlinearity + g-squared",
            Terms::RATE_MODEL,
        ),
    ]
}

fn names() -> Vec<String> {
    let mut out = vec![
        "asymmetry (ppm)".to_owned(),
        "nonlinearity, quadratic (ppm per deg/s)".to_owned(),
        "nonlinearity, cubic (ppm per (deg/s)^2)".to_owned(),
    ];
    for p in G2_PRODUCT_NAMES {
        out.push(format!("g-squared {p} (deg/h/g^2)"));
    }
    out
}

/// One run: a fit with each term set and the truth.
fn one_run(grade: GyroGrade, seed: u64, seconds: f64) -> (Vec<GyroFit>, GyroModel) {
    let gyro = GyroOptions::preset_drawn(grade, seed);
    let run = simulate_spot_level(&rig(), &options(seed, seconds, gyro)).unwrap();
    let truth = run.effective_gyro_truth().unwrap();
    let fit = |terms| {
        let o = GyroFitOptions {
            terms,
            ..GyroFitOptions::default()
        };
        fit_gyro(&run.attitude, &run.gyro, GyroReadStats::default(), &o)
            .unwrap()
            .fit
    };
    (term_sets().map(|(_, t)| fit(t)).to_vec(), truth)
}

/// `runs` spot-level runs (seeds 3000, 3001, ...) of `seconds` with a gyro of `grade`; prints
/// one line per run as it ends (stderr), then the tables.
pub fn rate_model_study(runs: usize, seconds: f64, grade: GyroGrade) -> RateModelStudy {
    let results: Vec<(usize, (Vec<GyroFit>, GyroModel))> = crate::study::in_parallel(runs, |r| {
        let out = one_run(grade, 3000 + r as u64, seconds);
        let nse: Vec<String> = out
            .0
            .iter()
            .map(|f| format!("{:.1}", check_gyro(f, &out.1).unwrap().0))
            .collect();
        eprintln!("run {r}: NSE by term set {}", nse.join(", "));
        (r, out)
    });
    let mut s = RateModelStudy {
        runs,
        ..RateModelStudy::default()
    };
    for (k, (terms, set)) in term_sets().into_iter().enumerate() {
        let mut t = TermsResult {
            terms: terms.to_owned(),
            parameters: set.count(),
            ..TermsResult::default()
        };
        let mut coefficients: Vec<Coefficient> = names()
            .into_iter()
            .map(|name| Coefficient {
                name,
                values: Vec::new(),
            })
            .collect();
        let mut poor = vec![0usize; N_PARAMS];
        for (_, (fits, truth)) in &results {
            let fit = &fits[k];
            let report = GyroReport::new(fit);
            for (c, (tv, f)) in coefficients
                .iter_mut()
                .zip(truth_values(truth).iter().zip(fitted_values(&report)))
            {
                if let Some(f) = f {
                    for i in 0..3 {
                        c.values.push((tv[i], f[i].value, f[i].std));
                    }
                }
            }
            let e =
                fit.model.to_vector() - truth.with_bias_epoch(fit.model.bias_epoch_s).to_vector();
            let sd = fit.std().to_vector();
            for p in (0..N_PARAMS).filter(|&p| fit.terms.free(p)) {
                let z = (e[p] / sd[p]).abs();
                t.within3.0 += usize::from(z < 3.0);
                t.within3.1 += 1;
                t.worst = t.worst.max(z);
            }
            t.nse += check_gyro(fit, truth).unwrap().0 / runs as f64;
            for i in 0..3 {
                t.scale_factor_std_ppm[i] += report.scale_factor_error_ppm[i].std / runs as f64;
                t.bias_std_deg_h[i] += report.bias_deg_h[i].std / runs as f64;
            }
            for (p, _) in fit.poorly_separated() {
                poor[p] += 1;
            }
            if let Some(r) = fit.range {
                for i in 0..3 {
                    let [lo, hi] = r.rate_rad_s[i];
                    s.max_rate_deg_s = s.max_rate_deg_s.max(lo.abs().max(hi.abs()) / DEG);
                }
                for i in 0..2 {
                    let [lo, hi] = r.force_m_s2[i];
                    s.max_tilt_g = s.max_tilt_g.max(lo.abs().max(hi.abs()) / STANDARD_GRAVITY);
                }
            }
        }
        t.coefficients = coefficients
            .into_iter()
            .filter(|c| !c.values.is_empty())
            .collect();
        t.poorly_separated = (0..N_PARAMS)
            .filter(|&p| poor[p] > 0)
            .map(|p| (PARAMETER_NAMES[p], poor[p]))
            .collect();
        s.fits.push(t);
    }
    s.print(grade, seconds);
    s
}

impl RateModelStudy {
    fn print(&self, grade: GyroGrade, seconds: f64) {
        println!(
            "grade {} ({} runs of {seconds} s, the gyro's asymmetry, nonlinearity and \
             g-squared drawn at the grade's magnitudes)",
            grade.name(),
            self.runs
        );
        println!(
            "motion: |rate| up to {:.1} deg/s, |f_x|, |f_y| up to {:.3} g",
            self.max_rate_deg_s, self.max_tilt_g
        );
        for t in &self.fits {
            println!();
            println!("fitted: {} ({} parameters)", t.terms, t.parameters);
            println!(
                "  within 3 sigma {} of {}, worst |error|/std {:.2}, mean NSE {:.2} ({} expected)",
                t.within3.0, t.within3.1, t.worst, t.nse, t.parameters
            );
            println!(
                "  mean std: scale factor {:.2} {:.2} {:.2} ppm, bias {:.2} {:.2} {:.2} deg/h",
                t.scale_factor_std_ppm[0],
                t.scale_factor_std_ppm[1],
                t.scale_factor_std_ppm[2],
                t.bias_std_deg_h[0],
                t.bias_std_deg_h[1],
                t.bias_std_deg_h[2]
            );
            if !t.coefficients.is_empty() {
                println!(
                    "  {:<42} {:>11} {:>11} {:>10} {:>13}",
                    "coefficient (per axis)", "RMS truth", "mean std", "resolved", "within 3 std"
                );
            }
            for c in &t.coefficients {
                println!(
                    "  {:<42} {:>11.3e} {:>11.3e} {:>5} of {:<3} {:>5} of {}",
                    c.name,
                    c.rms_truth(),
                    c.mean_std(),
                    c.resolved(),
                    c.values.len(),
                    c.within3(),
                    c.values.len()
                );
            }
            let poor: Vec<String> = t
                .poorly_separated
                .iter()
                .map(|(n, k)| format!("{n} ({k})"))
                .collect();
            println!(
                "  poorly separated (in how many runs): {}",
                if poor.is_empty() {
                    "none".to_owned()
                } else {
                    poor.join(", ")
                }
            );
        }
    }
}
