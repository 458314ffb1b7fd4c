//! The calibration certificate: what a lab hands its customer.
//!
//! [`gather`] reads a run's results directory (`gyrocal run -o DIR`: `gyro.json` with its
//! uncertainty budget, `rig-adjustment.json`, `attitude.mcap`, the PNG plots), hashes the
//! recording and the rig file it came from, and judges every coefficient against a
//! [`spec::Spec`] by the stated decision rule; [`Certificate::html`] renders it as one
//! self-contained HTML file (no network fetch: the plots are embedded, a Content Security
//! Policy forbids any other source), and [`print_pdf`] prints that with a headless Chromium.

pub mod file;
pub mod spec;
pub mod unit;

mod html;

use gyrocal_core::gyro::{G2_PRODUCT_NAMES, G2_PRODUCTS, Terms};
use gyrocal_io::files::rig::Rig;
use gyrocal_io::gyro::file::ReportRecord;
use gyrocal_io::gyro::file::{GyroFile, parse_gyro_file};
use gyrocal_io::gyro::report::Value;
use sha2::{Digest, Sha256};
use spec::{Spec, Verdict};
use std::io::Read;
use std::path::{Path, PathBuf};
use unit::Unit;

/// The run's PNG plots in its results directory, with their titles.
pub const PLOTS: [(&str, &str); 2] = [
    (
        gyrocal_io::run::RESIDUALS_PNG,
        "Residuals of the fit (attitude domain)",
    ),
    (
        gyrocal_io::run::ALLAN_PNG,
        "Allan deviation of the residuals",
    ),
];

/// The coverage factor of the expanded uncertainties.
pub const COVERAGE_K: f64 = 2.0;

/// What to certify.
#[derive(Debug, Clone, Default)]
pub struct Inputs {
    /// The run's results directory.
    pub results_dir: PathBuf,
    /// The attitude result, when not the directory's `attitude.mcap`.
    pub attitude: Option<PathBuf>,
    /// The recording the run measured (hashed; its name and size are shown).
    pub recording: Option<PathBuf>,
    /// The rig file (hashed; its survey and stated uncertainties are shown).
    pub rig: Option<PathBuf>,
    /// The unit.
    pub unit: Unit,
    /// The specification to judge against.
    pub spec: Option<PathBuf>,
}

/// A file the calibration rests on, identified.
#[derive(Debug, Clone, PartialEq)]
pub struct FileId {
    /// Where it was.
    pub path: PathBuf,
    /// Its size (bytes).
    pub bytes: u64,
    /// Its SHA-256, hex.
    pub sha256: String,
}

/// The optical reference as the certificate states it.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Reference {
    /// The rig file.
    pub rig_file: Option<FileId>,
    /// The rig's name.
    pub rig_name: Option<String>,
    /// Surveyed markers in the rig file.
    pub markers: Option<usize>,
    /// The survey's standard deviation per coordinate (mm), when the rig gives one.
    pub marker_sigma_mm: Option<f64>,
    /// The recording.
    pub recording: Option<FileId>,
    /// The rig's self-calibration, when the run made one.
    pub self_calibration: Option<SelfCalibrationSummary>,
    /// The budget's sources with a covariance.
    pub budget_sources: Vec<String>,
    /// Sources taken as exact, with why.
    pub exact: Vec<String>,
}

/// The bundle adjustment's summary (`rig-adjustment.json`).
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
pub struct SelfCalibrationSummary {
    /// Spot frames in the adjustment.
    pub frames: usize,
    /// Its cost (chi-square).
    pub cost: f64,
    /// Its degrees of freedom.
    pub degrees_of_freedom: usize,
    /// Markers whose survey the images contradict.
    #[serde(default)]
    pub markers_disagreeing: Vec<serde_json::Value>,
    /// Spots left out as outliers.
    #[serde(default)]
    pub outlier_spots: usize,
}

/// One calibrated coefficient.
#[derive(Debug, Clone, PartialEq)]
pub struct Coefficient {
    /// Its name in specifications (`scale_factor_error_ppm.x`).
    pub name: String,
    /// What it is, for a reader.
    pub label: String,
    /// Its unit.
    pub unit: &'static str,
    /// The value with its uncertainties and budget.
    pub value: Value,
    /// Its combined standard uncertainty: the budget's total, else the fit's alone.
    pub standard: f64,
    /// Whether `standard` covers the reference (the budget was made).
    pub covers_reference: bool,
    /// The specification's limit and the verdict, when the specification has one.
    pub judged: Option<(spec::Limit, Verdict)>,
}

impl Coefficient {
    /// The expanded uncertainty `U = k u` (`k` = [`COVERAGE_K`]).
    pub fn expanded(&self) -> f64 {
        COVERAGE_K * self.standard
    }
}

/// The fit's checks of itself.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Checks {
    /// Residual RMS on the fitted 70 % and on the held-out 30 % (arcsec).
    pub holdout_arcsec: Option<(f64, f64)>,
    /// The linearity check's worst rise ratio and whether the uncertainties hold by it.
    pub linearity: Option<(f64, bool)>,
    /// Chi-square per degree of freedom of the fit.
    pub chi2_per_dof: f64,
    /// Residual RMS (arcsec).
    pub residual_rms_arcsec: f64,
    /// Angle random walk per axis (deg/sqrt(h)), from the residuals' Allan deviation.
    pub arw_deg_sqrt_h: Option<[Option<f64>; 3]>,
    /// How the rate noise was found (`estimated`, `upper_bound`, `given`).
    pub rate_noise: String,
    /// The rates and specific forces the motion covered, over which the calibration holds.
    pub motion_range: Option<gyrocal_core::gyro::MotionRange>,
}

/// Everything a certificate states.
#[derive(Debug, Clone)]
pub struct Certificate {
    /// The unit.
    pub unit: Unit,
    /// The software that made the calibration (this build's version).
    pub software: String,
    /// The results directory.
    pub results_dir: PathBuf,
    /// The reference.
    pub reference: Reference,
    /// The coefficients, in the report's order.
    pub coefficients: Vec<Coefficient>,
    /// The specification's name and file, when one was given.
    pub spec: Option<(Option<String>, PathBuf)>,
    /// The unit's verdict (`None` without a specification or a judged coefficient).
    pub verdict: Option<Verdict>,
    /// The fit's checks.
    pub checks: Checks,
    /// What a reader must know before trusting the numbers.
    pub warnings: Vec<String>,
    /// The attitude plot (SVG), when the attitude result could be read.
    pub attitude_svg: Option<String>,
    /// The PNG plots found, with their titles.
    pub plots: Vec<(String, Vec<u8>)>,
}

/// Why a certificate cannot be made.
#[derive(Debug, thiserror::Error)]
pub enum CertificateError {
    /// The specification is malformed.
    #[error(transparent)]
    Spec(#[from] spec::SpecError),
    /// The rig file cannot be read.
    #[error("{0}")]
    Rig(String),
    /// A file cannot be read or hashed.
    #[error("reading {}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A file is not what it should be.
    #[error("{}: {message}", path.display())]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// Writing the certificate failed or would replace a file.
    #[error(transparent)]
    Write(#[from] gyrocal_output::write::WriteError),
    /// No browser to print the PDF with.
    #[error(
        "printing the PDF needs a Chromium-based browser on PATH (one of {tried}); install one \
         (Debian, Ubuntu: apt-get install chromium) or print the HTML certificate from any \
         browser"
    )]
    NoBrowser {
        /// The names looked for.
        tried: String,
    },
    /// The browser failed to print.
    #[error("{browser} could not print {}: {message}", html.display())]
    Print {
        /// The browser.
        browser: String,
        /// The certificate printed.
        html: PathBuf,
        /// What it said.
        message: String,
    },
}

/// The SHA-256 and size of a file, read in 1 MiB blocks.
pub fn identify(path: &Path) -> Result<FileId, CertificateError> {
    let io = |source| CertificateError::Io {
        path: path.to_owned(),
        source,
    };
    let mut f = std::fs::File::open(path).map_err(io)?;
    let mut hash = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    let mut bytes = 0u64;
    loop {
        let n = f.read(&mut buf).map_err(io)?;
        if n == 0 {
            break;
        }
        hash.update(&buf[..n]);
        bytes += n as u64;
    }
    let sha256 = hash.finalize().iter().map(|b| format!("{b:02x}")).collect();
    Ok(FileId {
        path: path.to_owned(),
        bytes,
        sha256,
    })
}

const AXES: [&str; 3] = ["x", "y", "z"];

/// Where a coefficient is in a gyro report, and its name in specifications and certificates.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Slot {
    /// Scale-factor error of an axis (ppm): `scale_factor_error_ppm.x`.
    ScaleFactor(usize),
    /// Misalignment of axis `i` towards `j` (arcsec, `i != j`): `misalignment_arcsec.xy`.
    Misalignment(usize, usize),
    /// Bias of an axis (deg/h): `bias_deg_h.x`.
    Bias(usize),
    /// g-sensitivity of rate `i` to specific force `j` (deg/h/g): `g_sensitivity_deg_h_g.xy`.
    GSensitivity(usize, usize),
    /// Clock offset (us): `time_offset_us`.
    TimeOffset,
    /// Scale-factor asymmetry of an axis (ppm): `scale_factor_asymmetry_ppm.x`.
    Asymmetry(usize),
    /// Quadratic scale-factor nonlinearity of an axis (ppm per deg/s):
    /// `nonlinearity_quadratic_ppm_per_deg_s.x`.
    NonlinearityQuadratic(usize),
    /// Cubic scale-factor nonlinearity of an axis (ppm per (deg/s)^2):
    /// `nonlinearity_cubic_ppm_per_deg_s2.x`.
    NonlinearityCubic(usize),
    /// g-squared sensitivity of rate `i` to product `p` of the specific force (deg/h/g^2,
    /// products `xx, yy, xy, xz, yz`): `g_squared_deg_h_g2.x_xy`.
    GSquared(usize, usize),
}

impl Slot {
    /// Every coefficient a calibration may have, in the report's order.
    pub fn all() -> Vec<Slot> {
        let mut out: Vec<Slot> = (0..3).map(Slot::ScaleFactor).collect();
        for i in 0..3 {
            for j in (0..3).filter(|&j| j != i) {
                out.push(Slot::Misalignment(i, j));
            }
        }
        out.extend((0..3).map(Slot::Bias));
        for i in 0..3 {
            out.extend((0..3).map(|j| Slot::GSensitivity(i, j)));
        }
        out.push(Slot::TimeOffset);
        out.extend((0..3).map(Slot::Asymmetry));
        out.extend((0..3).map(Slot::NonlinearityQuadratic));
        out.extend((0..3).map(Slot::NonlinearityCubic));
        for i in 0..3 {
            out.extend((0..G2_PRODUCTS).map(|p| Slot::GSquared(i, p)));
        }
        out
    }

    /// Its name in specifications.
    pub fn name(self) -> String {
        match self {
            Slot::ScaleFactor(i) => format!("scale_factor_error_ppm.{}", AXES[i]),
            Slot::Misalignment(i, j) => format!("misalignment_arcsec.{}{}", AXES[i], AXES[j]),
            Slot::Bias(i) => format!("bias_deg_h.{}", AXES[i]),
            Slot::GSensitivity(i, j) => format!("g_sensitivity_deg_h_g.{}{}", AXES[i], AXES[j]),
            Slot::TimeOffset => "time_offset_us".into(),
            Slot::Asymmetry(i) => format!("scale_factor_asymmetry_ppm.{}", AXES[i]),
            Slot::NonlinearityQuadratic(i) => {
                format!("nonlinearity_quadratic_ppm_per_deg_s.{}", AXES[i])
            }
            Slot::NonlinearityCubic(i) => {
                format!("nonlinearity_cubic_ppm_per_deg_s2.{}", AXES[i])
            }
            Slot::GSquared(i, p) => {
                format!("g_squared_deg_h_g2.{}_{}", AXES[i], G2_PRODUCT_NAMES[p])
            }
        }
    }

    /// What it is, for a reader.
    pub fn label(self) -> String {
        match self {
            Slot::ScaleFactor(i) => format!("scale-factor error, {}", AXES[i]),
            Slot::Misalignment(i, j) => {
                format!("misalignment, {} axis towards {}", AXES[i], AXES[j])
            }
            Slot::Bias(i) => format!("bias, {}", AXES[i]),
            Slot::GSensitivity(i, j) => format!(
                "g-sensitivity, {} rate per {} specific force",
                AXES[i], AXES[j]
            ),
            Slot::TimeOffset => "clock offset (gyro to cameras)".into(),
            Slot::Asymmetry(i) => format!("scale-factor asymmetry, {}", AXES[i]),
            Slot::NonlinearityQuadratic(i) => {
                format!("scale-factor nonlinearity, quadratic, {}", AXES[i])
            }
            Slot::NonlinearityCubic(i) => format!("scale-factor nonlinearity, cubic, {}", AXES[i]),
            Slot::GSquared(i, p) => {
                let product = match G2_PRODUCT_NAMES[p].as_bytes() {
                    [a, b] if a == b => format!("f_{}^2", *a as char),
                    [a, b] => format!("f_{} f_{}", *a as char, *b as char),
                    _ => G2_PRODUCT_NAMES[p].to_owned(),
                };
                format!("g-squared, {} rate per {product}", AXES[i])
            }
        }
    }

    /// Its unit.
    pub fn unit(self) -> &'static str {
        match self {
            Slot::ScaleFactor(_) => "ppm",
            Slot::Misalignment(..) => "arcsec",
            Slot::Bias(_) => "deg/h",
            Slot::GSensitivity(..) => "deg/h/g",
            Slot::TimeOffset => "us",
            Slot::Asymmetry(_) => "ppm",
            Slot::NonlinearityQuadratic(_) => "ppm/(deg/s)",
            Slot::NonlinearityCubic(_) => "ppm/(deg/s)^2",
            Slot::GSquared(..) => "deg/h/g^2",
        }
    }

    /// Its value in a report (`None` for a further term the report does not hold).
    pub fn value(self, r: &ReportRecord) -> Option<Value> {
        let n = r.scale_factor_nonlinearity.as_ref();
        match self {
            Slot::ScaleFactor(i) => Some(r.scale_factor_error_ppm[i]),
            Slot::Misalignment(i, j) => Some(r.misalignment_arcsec[i][j]),
            Slot::Bias(i) => Some(r.bias_deg_h[i]),
            Slot::GSensitivity(i, j) => Some(r.g_sensitivity_deg_h_g[i][j]),
            Slot::TimeOffset => Some(r.time_offset_us),
            Slot::Asymmetry(i) => r.scale_factor_asymmetry_ppm.map(|a| a[i]),
            Slot::NonlinearityQuadratic(i) => n.map(|n| n.quadratic_ppm_per_deg_s[i]),
            Slot::NonlinearityCubic(i) => n.map(|n| n.cubic_ppm_per_deg_s2[i]),
            Slot::GSquared(i, p) => r.g_squared_deg_h_g2.map(|d| d[i][p]),
        }
    }

    /// Whether a fit with these terms estimates it.
    pub fn estimated(self, t: &Terms) -> bool {
        match self {
            Slot::ScaleFactor(_) | Slot::Misalignment(..) => t.k,
            Slot::Bias(_) => t.bias,
            Slot::GSensitivity(..) => t.g_sensitivity,
            Slot::TimeOffset => t.time_offset,
            Slot::Asymmetry(_) => t.asymmetry,
            Slot::NonlinearityQuadratic(_) | Slot::NonlinearityCubic(_) => t.nonlinearity,
            Slot::GSquared(..) => t.g_squared,
        }
    }
}

/// The report's coefficients the fit estimated; the error names one the report lacks.
fn coefficients(g: &GyroFile) -> Result<Vec<(String, String, &'static str, Value)>, String> {
    Slot::all()
        .into_iter()
        .filter(|s| s.estimated(&g.fit.terms))
        .map(|s| match s.value(&g.report) {
            Some(v) => Ok((s.name(), s.label(), s.unit(), v)),
            None => Err(format!(
                "its fit estimates {} but its report has no value for it",
                s.name()
            )),
        })
        .collect()
}

/// The names of every coefficient a calibration may have (what a specification may limit):
/// `scale_factor_error_ppm.x`, `misalignment_arcsec.xy`, `bias_deg_h.x`,
/// `g_sensitivity_deg_h_g.xy`, `time_offset_us`, ...
pub fn coefficient_names() -> Vec<String> {
    Slot::all().into_iter().map(Slot::name).collect()
}

/// Reads a specification and checks it names coefficients a calibration can have.
pub fn read_spec(path: &Path) -> Result<Spec, CertificateError> {
    Ok(Spec::read(path, &coefficient_names())?)
}

fn read_json(path: &Path) -> Result<serde_json::Value, CertificateError> {
    let bytes = std::fs::read(path).map_err(|source| CertificateError::Io {
        path: path.to_owned(),
        source,
    })?;
    serde_json::from_slice(&bytes).map_err(|e| CertificateError::Invalid {
        path: path.to_owned(),
        message: format!("not JSON: {e}"),
    })
}

/// The attitude result of a results directory: `attitude.mcap` (`gyrocal run`), else the one
/// `*.attitude.mcap` (`gyrocal demo --certificate`).
fn attitude_in(dir: &Path) -> PathBuf {
    let run = dir.join(gyrocal_io::run::ATTITUDE_MCAP);
    if run.exists() {
        return run;
    }
    let found: Vec<PathBuf> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .filter_map(|e| Some(e.ok()?.path()))
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.ends_with(".attitude.mcap"))
        })
        .collect();
    match found.as_slice() {
        [one] => one.clone(),
        _ => run,
    }
}

/// Gathers a certificate from a run's results (see the crate's documentation).
pub fn gather(inputs: &Inputs) -> Result<Certificate, CertificateError> {
    let dir = &inputs.results_dir;
    let gyro_path = dir.join(gyrocal_io::run::GYRO_FILE);
    // Read once: the typed report, and the fields only its JSON has (hold-out, Allan).
    let bytes = std::fs::read(&gyro_path).map_err(|source| CertificateError::Io {
        path: gyro_path.clone(),
        source,
    })?;
    let invalid = |message: String| CertificateError::Invalid {
        path: gyro_path.clone(),
        message,
    };
    let gyro = parse_gyro_file(&bytes).map_err(invalid)?;
    let raw: serde_json::Value =
        serde_json::from_slice(&bytes).map_err(|e| invalid(format!("not JSON: {e}")))?;
    let mut warnings = Vec::new();

    let spec = match &inputs.spec {
        Some(p) => Some((read_spec(p)?, p.clone())),
        None => None,
    };
    let mut coefficients_out = Vec::new();
    for (name, label, unit, value) in coefficients(&gyro).map_err(invalid)? {
        let (standard, covers_reference) = match value.std_total {
            Some(t) => (t, true),
            None => (value.std, false),
        };
        let judged = spec.as_ref().and_then(|(s, _)| {
            let limit = *s.limit(&name)?;
            Some((
                limit,
                spec::decide(value.value, COVERAGE_K * standard, limit.interval()),
            ))
        });
        coefficients_out.push(Coefficient {
            name,
            label,
            unit,
            value,
            standard,
            covers_reference,
            judged,
        });
    }
    let verdict = spec::overall(coefficients_out.iter().filter_map(|c| Some(c.judged?.1)));
    if let Some((s, _)) = &spec {
        for name in coefficient_names() {
            if s.limit(&name).is_some() && !coefficients_out.iter().any(|c| c.name == name) {
                warnings.push(format!(
                    "the specification limits {name}, which this calibration did not estimate"
                ));
            }
        }
    }
    if let Some((s, p)) = &spec
        && verdict.is_none()
    {
        warnings.push(format!(
            "the specification {} limits none of this calibration's coefficients",
            s.name.clone().unwrap_or_else(|| p.display().to_string())
        ));
    }

    // The reference.
    let mut reference = Reference::default();
    match &gyro.report.budget {
        Some(b) => {
            reference.budget_sources = b.sources.clone();
            reference.exact = b.exact.clone();
            if b.frames_held > 0 {
                warnings.push(format!(
                    "{} of the {} frames posed again for the budget kept their nominal pose \
                     (a different association): the reference's share may be underestimated",
                    b.frames_held, b.frames
                ));
            }
        }
        None => warnings.push(
            "the report has no uncertainty budget: the uncertainties cover the fit's \
             statistics only, not the optical reference's own errors (camera calibration, \
             marker survey, beams)"
                .into(),
        ),
    }
    for e in &reference.exact {
        warnings.push(format!("taken as exact: {e}"));
    }
    if let Some(p) = &inputs.rig {
        let rig = Rig::read(p).map_err(|e| CertificateError::Rig(e.to_string()))?;
        reference.rig_name = Some(rig.name.clone());
        reference.markers = Some(rig.all_markers().len());
        reference.marker_sigma_mm = rig.marker_sigma_mm;
        reference.rig_file = Some(identify(p)?);
    } else {
        warnings
            .push("the rig file was not given: it is not identified on this certificate".into());
    }
    match &inputs.recording {
        Some(p) => reference.recording = Some(identify(p)?),
        None => warnings
            .push("the recording was not given: it is not identified on this certificate".into()),
    }
    let adjustment = dir.join(gyrocal_io::self_calibration::ADJUSTMENT_FILE);
    if adjustment.exists() {
        let v = read_json(&adjustment)?;
        let summary: SelfCalibrationSummary =
            serde_json::from_value(v).map_err(|e| CertificateError::Invalid {
                path: adjustment.clone(),
                message: format!("not a rig adjustment: {e}"),
            })?;
        if !summary.markers_disagreeing.is_empty() {
            warnings.push(format!(
                "the self-calibration found {} markers whose survey the images contradict",
                summary.markers_disagreeing.len()
            ));
        }
        reference.self_calibration = Some(summary);
    }

    // The fit's checks.
    let fit = &gyro.fit;
    let num = |v: &serde_json::Value| v.as_f64();
    let mut checks = Checks {
        chi2_per_dof: fit.chi2 / (fit.dof.max(1) as f64),
        residual_rms_arcsec: fit.residual_rms_rad.to_degrees() * 3600.0,
        rate_noise: serde_json::to_value(fit.rate_noise)
            .ok()
            .and_then(|v| v.as_str().map(str::to_owned))
            .unwrap_or_default(),
        motion_range: fit.range,
        ..Checks::default()
    };
    if !(fit.terms.asymmetry && fit.terms.nonlinearity) {
        warnings.push(gyrocal_io::gyro::report::RATE_TERMS_LEFT_OUT.into());
    }
    for (p, share) in fit.poorly_separated() {
        let name = gyrocal_core::gyro::PARAMETER_NAMES[p];
        let partner = match fit.most_correlated(p) {
            Some((q, rho)) => format!(
                ", mimicked by {} (correlation {rho:+.4})",
                gyrocal_core::gyro::PARAMETER_NAMES[q]
            ),
            None => String::new(),
        };
        warnings.push(format!(
            "parameter {name} is poorly separated by the motion (the others leave it {share:.1e} \
             of its information{partner}): its value rests on what the motion barely shows, \
             and its uncertainty is large for it"
        ));
    }
    if let (Some(a), Some(b)) = (
        num(&raw["holdout"]["residual_rms_fit_arcsec"]),
        num(&raw["holdout"]["residual_rms_holdout_arcsec"]),
    ) {
        checks.holdout_arcsec = Some((a, b));
        if b > 1.5 * a {
            warnings.push(format!(
                "the held-out 30 % of the record has residuals {:.2} times those of the fitted \
                 70 %: the model may not describe the unit over the whole record",
                b / a
            ));
        }
    }
    if let Some(l) = &fit.linearity {
        let worst = l.worst();
        let holds = worst <= gyrocal_core::gyro::Linearity::TOLERANCE;
        checks.linearity = Some((worst, holds));
        if !holds {
            warnings.push(format!(
                "the fit is not linear over one standard deviation (worst rise ratio {worst:.2}): \
                 the uncertainties are approximate"
            ));
        }
    }
    if checks.rate_noise == "upper_bound" {
        warnings.push(
            "the gyro's rate noise is below what the attitude resolves over this record: an \
             upper bound is used, so the statistical uncertainties are conservative"
                .into(),
        );
    }
    if let Some(arw) = raw["allan"]["angle_random_walk_deg_sqrt_h"].as_array() {
        let axis = |i: usize| arw.get(i).and_then(serde_json::Value::as_f64);
        checks.arw_deg_sqrt_h = Some([axis(0), axis(1), axis(2)]);
    }

    // Plots.
    let attitude_path = inputs.attitude.clone().unwrap_or_else(|| attitude_in(dir));
    let attitude_svg = match gyrocal_io::gyro::read_attitude(&attitude_path) {
        Ok((samples, _)) => Some(html::attitude_svg(&samples)),
        Err(e) => {
            warnings.push(format!("no attitude plot: {e}"));
            None
        }
    };
    let mut plots = Vec::new();
    for (file, title) in PLOTS {
        let p = dir.join(file);
        match std::fs::read(&p) {
            Ok(bytes) if bytes.starts_with(b"\x89PNG\r\n\x1a\n") => {
                plots.push((title.to_owned(), bytes))
            }
            Ok(_) => warnings.push(format!("{}: not a PNG, left out", p.display())),
            Err(_) => warnings.push(format!("{}: missing, left out", p.display())),
        }
    }

    Ok(Certificate {
        unit: inputs.unit.clone(),
        software: format!("gyrocal {}", env!("CARGO_PKG_VERSION")),
        results_dir: dir.clone(),
        reference,
        coefficients: coefficients_out,
        spec: spec.map(|(s, p)| (s.name, p)),
        verdict,
        checks,
        warnings,
        attitude_svg,
        plots,
    })
}

/// What a certificate concluded, for machines: written beside the HTML as `<name>.json`
/// ([`summary_path`]), printed by `gyrocal certificate --json`, read by the viewer.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Summary {
    /// The unit's verdict (`None`: not judged).
    pub verdict: Option<Verdict>,
    /// The specification's name (or file), when one was given.
    pub spec: Option<String>,
    /// Every coefficient.
    pub coefficients: Vec<SummaryRow>,
    /// The certificate's warnings.
    pub warnings: Vec<String>,
}

/// One coefficient of a [`Summary`].
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SummaryRow {
    /// Its name in specifications.
    pub name: String,
    /// Its value.
    pub value: f64,
    /// Its combined standard uncertainty.
    pub standard_uncertainty: f64,
    /// Its expanded uncertainty (k = [`COVERAGE_K`]).
    pub expanded_uncertainty: f64,
    /// Its unit.
    pub unit: String,
    /// The specification's limit, as written for a reader.
    pub limit: Option<String>,
    /// Its verdict.
    pub verdict: Option<Verdict>,
}

/// The summary's file beside a certificate: `certificate.html` -> `certificate.json`.
pub fn summary_path(html: &Path) -> PathBuf {
    html.with_extension("json")
}

/// Reads a certificate's summary (`certificate.json`).
pub fn read_summary(path: &Path) -> Result<Summary, CertificateError> {
    serde_json::from_value(read_json(path)?).map_err(|e| CertificateError::Invalid {
        path: path.to_owned(),
        message: format!("not a certificate summary: {e}"),
    })
}

impl Certificate {
    /// The certificate as one self-contained HTML document.
    pub fn html(&self) -> String {
        html::render(self)
    }

    /// What it concluded.
    pub fn summary(&self) -> Summary {
        Summary {
            verdict: self.verdict,
            spec: self
                .spec
                .as_ref()
                .map(|(n, p)| n.clone().unwrap_or_else(|| p.display().to_string())),
            coefficients: self
                .coefficients
                .iter()
                .map(|c| SummaryRow {
                    name: c.name.clone(),
                    value: c.value.value,
                    standard_uncertainty: c.standard,
                    expanded_uncertainty: c.expanded(),
                    unit: c.unit.into(),
                    limit: c.judged.map(|(l, _)| l.describe()),
                    verdict: c.judged.map(|(_, v)| v),
                })
                .collect(),
            warnings: self.warnings.clone(),
        }
    }

    /// Writes [`Certificate::html`] to `path` and its [`Summary`] beside it
    /// ([`summary_path`]), atomically; existing files are replaced only with `force`, and
    /// neither is written if either exists without it.
    pub fn write_html(&self, path: &Path, force: bool) -> Result<(), CertificateError> {
        let json = summary_path(path);
        if !force {
            for p in [path, json.as_path()] {
                if p.exists() {
                    return Err(
                        gyrocal_output::write::WriteError::Exists { path: p.to_owned() }.into(),
                    );
                }
            }
        }
        let summary = serde_json::to_vec_pretty(&self.summary()).unwrap_or_default();
        gyrocal_output::write::write_atomic(&json, &summary, force)?;
        gyrocal_output::write::write_atomic(path, self.html().as_bytes(), force)?;
        Ok(())
    }
}

/// The browsers [`print_pdf`] looks for on `PATH`, in order.
pub const BROWSERS: [&str; 4] = [
    "chromium",
    "chromium-browser",
    "google-chrome",
    "google-chrome-stable",
];

/// The first of [`BROWSERS`] on `PATH`.
pub fn find_browser() -> Option<PathBuf> {
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path)
        .flat_map(|d| BROWSERS.iter().map(move |b| d.join(b)))
        .find(|p| p.is_file())
}

/// Prints the HTML certificate `html` to `pdf` with a headless Chromium (A4, as laid out by the
/// certificate's print style), atomically and never over an existing file unless `force`.
pub fn print_pdf(html: &Path, pdf: &Path, force: bool) -> Result<(), CertificateError> {
    let browser = find_browser().ok_or_else(|| CertificateError::NoBrowser {
        tried: BROWSERS.join(", "),
    })?;
    if !force && pdf.exists() {
        return Err(gyrocal_output::write::WriteError::Exists {
            path: pdf.to_owned(),
        }
        .into());
    }
    let io = |path: &Path| {
        let path = path.to_owned();
        move |source| CertificateError::Io { path, source }
    };
    let html = std::fs::canonicalize(html).map_err(io(html))?;
    let dir = match pdf.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_owned(),
        _ => PathBuf::from("."),
    };
    let temp = gyrocal_output::write::output_tempfile_builder(".pdf")
        .tempfile_in(&dir)
        .map_err(io(pdf))?;
    let profile = tempfile::Builder::new()
        .prefix("gyrocal-browser-")
        .tempdir()
        .map_err(io(pdf))?;
    let out = std::process::Command::new(&browser)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--no-first-run",
            "--no-pdf-header-footer",
            "--print-to-pdf-no-header",
        ])
        .arg(format!("--user-data-dir={}", profile.path().display()))
        .arg(format!("--print-to-pdf={}", temp.path().display()))
        .arg(format!("file://{}", html.display()))
        .stdin(std::process::Stdio::null())
        .output()
        .map_err(io(&browser))?;
    let printed = std::fs::metadata(temp.path()).map(|m| m.len()).unwrap_or(0);
    if !out.status.success() || printed == 0 {
        let stderr = String::from_utf8_lossy(&out.stderr);
        return Err(CertificateError::Print {
            browser: browser.display().to_string(),
            html,
            message: format!(
                "{} ({} bytes written): {}",
                out.status,
                printed,
                stderr.lines().rev().take(3).collect::<Vec<_>>().join(" / ")
            ),
        });
    }
    gyrocal_output::write::persist(temp.into_temp_path(), pdf, force)?;
    Ok(())
}
