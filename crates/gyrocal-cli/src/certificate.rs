//! `gyrocal certificate`: the calibration certificate of a run's results (HTML, and PDF
//! through a headless Chromium), and the flags `run --certificate` and `demo --certificate`
//! share with it.

use anyhow::{Context, Result};
use gyrocal_certificate::unit::Unit;
use gyrocal_certificate::{Certificate, Inputs, gather, print_pdf};
use std::path::{Path, PathBuf};

/// The certificate's file name in a results directory (`run --certificate`).
pub const CERTIFICATE_HTML: &str = "certificate.html";

/// What a certificate states beyond the results: the unit, the specification, the PDF.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct CertificateArgs {
    /// The unit and the calibration's circumstances (TOML: model, serial, operator, date,
    /// temperature_c, customer, notes); the flags below override it.
    #[arg(long, value_name = "FILE")]
    pub unit: Option<PathBuf>,
    /// The unit's model.
    #[arg(long = "unit-model", value_name = "TEXT")]
    pub model: Option<String>,
    /// The unit's serial number.
    #[arg(long = "unit-serial", value_name = "TEXT")]
    pub serial: Option<String>,
    /// Who calibrated it.
    #[arg(long, value_name = "NAME")]
    pub operator: Option<String>,
    /// The calibration's date (as it should read, e.g. 2026-12-24).
    #[arg(long, value_name = "DATE")]
    pub date: Option<String>,
    /// The temperature during the calibration (degrees Celsius).
    #[arg(long, value_name = "C")]
    pub temperature_c: Option<f64>,
    /// The customer.
    #[arg(long, value_name = "NAME")]
    pub customer: Option<String>,
    /// A specification (TOML: limits per coefficient) to judge the unit against: pass, fail or
    /// indeterminate per coefficient, guarded by the expanded uncertainty (ILAC-G8).
    #[arg(long, value_name = "FILE")]
    pub spec: Option<PathBuf>,
    /// Also print the certificate to this PDF (needs Chromium or Chrome on PATH).
    #[arg(long, value_name = "FILE")]
    pub pdf: Option<PathBuf>,
}

impl CertificateArgs {
    /// Reads the unit and specification files and refuses an existing certificate before a
    /// long run makes the results: a mistake shows at once, not an hour later.
    pub fn check_before(&self, html: &Path, force: bool) -> Result<()> {
        self.unit()?;
        if self.pdf.is_some() && gyrocal_certificate::find_browser().is_none() {
            return Err(gyrocal_certificate::CertificateError::NoBrowser {
                tried: gyrocal_certificate::BROWSERS.join(", "),
            }
            .into());
        }
        if let Some(p) = &self.spec {
            gyrocal_certificate::read_spec(p)?;
        }
        if !force {
            let json = gyrocal_certificate::summary_path(html);
            for p in [html, json.as_path()]
                .into_iter()
                .chain(self.pdf.as_deref())
            {
                if p.exists() {
                    anyhow::bail!("{} already exists; pass --force to replace it", p.display());
                }
            }
        }
        Ok(())
    }

    fn unit(&self) -> Result<Unit> {
        let base = match &self.unit {
            Some(p) => Unit::read(p)?,
            None => Unit::default(),
        };
        Ok(base.overridden_by(Unit {
            model: self.model.clone(),
            serial: self.serial.clone(),
            operator: self.operator.clone(),
            date: self.date.clone(),
            temperature_c: self.temperature_c,
            customer: self.customer.clone(),
            notes: None,
        }))
    }
}

/// `gyrocal certificate RESULT_DIR -o cert.html`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// A run's results directory (`gyrocal run -o DIR`: gyro.json, rig-adjustment.json,
    /// attitude.mcap, the plots).
    pub results: PathBuf,
    /// The certificate (HTML, one self-contained file).
    #[arg(short, long)]
    pub output: PathBuf,
    /// The recording the run measured (identified on the certificate by its SHA-256).
    #[arg(long, value_name = "FILE")]
    pub recording: Option<PathBuf>,
    /// The rig file of the run (identified by its SHA-256; its survey is stated).
    #[arg(long, value_name = "FILE")]
    pub rig: Option<PathBuf>,
    #[command(flatten)]
    pub certificate: CertificateArgs,
    #[command(flatten)]
    pub replace: crate::flags::Force,
    #[command(flatten)]
    pub print: crate::flags::Json,
}

/// Makes the certificate of `results` into `html` (and the PDF if asked); returns it.
pub fn write(
    results: &Path,
    attitude: Option<&Path>,
    recording: Option<&Path>,
    rig: Option<&Path>,
    args: &CertificateArgs,
    html: &Path,
    force: bool,
) -> Result<Certificate> {
    args.check_before(html, force)?;
    let cert = gather(&Inputs {
        results_dir: results.to_owned(),
        attitude: attitude.map(Path::to_owned),
        recording: recording.map(Path::to_owned),
        rig: rig.map(Path::to_owned),
        unit: args.unit()?,
        spec: args.spec.clone(),
    })
    .with_context(|| format!("the certificate of {}", results.display()))?;
    cert.write_html(html, force)?;
    if let Some(pdf) = &args.pdf {
        print_pdf(html, pdf, force)?;
    }
    Ok(cert)
}

/// Prints what a certificate says in a few lines.
pub fn print_summary(cert: &Certificate, html: &Path, pdf: Option<&Path>) {
    let verdict = cert
        .verdict
        .map_or("not judged (no specification)", |v| v.word());
    println!("certificate: {} ({verdict})", html.display());
    for c in cert.coefficients.iter().filter(|c| c.judged.is_some()) {
        let (limit, v) = c.judged.expect("filtered");
        println!(
            "  {:<28} {:>12.4} +- {:<10.4} {:<7} limit {:<18} {}",
            c.name,
            c.value.value,
            c.expanded(),
            c.unit,
            limit.describe(),
            v.word()
        );
    }
    for w in &cert.warnings {
        println!("  warning: {w}");
    }
    if let Some(p) = pdf {
        println!("  printed to {}", p.display());
    }
}

pub fn run(args: &Args) -> Result<()> {
    let cert = write(
        &args.results,
        None,
        args.recording.as_deref(),
        args.rig.as_deref(),
        &args.certificate,
        &args.output,
        args.replace.force,
    )?;
    if args.print.json {
        let mut json = serde_json::to_value(cert.summary())?;
        json["certificate"] = serde_json::json!(args.output);
        json["pdf"] = serde_json::json!(args.certificate.pdf);
        println!("{}", serde_json::to_string_pretty(&json)?);
    } else {
        print_summary(&cert, &args.output, args.certificate.pdf.as_deref());
    }
    Ok(())
}
