//! The gyro report's uncertainty budget (a run's `gyro.json`): each main coefficient's value
//! (and the rate model's further terms, when estimated) with its statistical, reference and
//! total standard deviation and the share of each source (docs/uncertainty.md), and the
//! sources taken as exact.

use crate::data::ReportTrack;
use egui::Ui;
use gyrocal_certificate::Slot;
use gyrocal_io::gyro::Value;

/// What the table drew, for tests.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BudgetDrawn {
    /// Coefficient rows.
    pub rows: usize,
    /// Source columns with a covariance.
    pub sources: usize,
    /// Sources taken as exact.
    pub exact: usize,
    /// Rows with a certificate's verdict.
    pub judged: usize,
}

/// The columns by source, as the command line's table names them.
const SOURCES: [(&str, &str); 4] = [
    ("camera calibration", "camera cal."),
    ("marker survey", "survey"),
    ("beam angles", "beams"),
    ("spot frames", "spot frames"),
];

/// A source's share of `v`: `None` without a budget, "exact" for a source taken as exact.
fn share(v: &Value, source: &str) -> Option<f64> {
    let b = v.budget?;
    match source {
        "camera calibration" => b.camera_calibration,
        "marker survey" => b.marker_survey,
        "beam angles" => b.beam_angles,
        _ => b.spot_frames,
    }
}

/// Draws the report's budget; returns what it drew.
pub fn budget_table(ui: &mut Ui, track: &ReportTrack) -> BudgetDrawn {
    let r = &track.report;
    let name = track
        .path
        .file_name()
        .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
    let mut drawn = BudgetDrawn::default();
    let Some(b) = &r.budget else {
        ui.label(format!(
            "{name}: no uncertainty budget (the reference's errors are not included; values \
             +- statistical std)"
        ));
        return drawn;
    };
    drawn.sources = b.sources.len();
    drawn.exact = b.exact.len();
    egui::CollapsingHeader::new(format!("uncertainty budget ({name})"))
        .id_salt("budget")
        .default_open(true)
        .show(ui, |ui| {
            // Label, value, decimals, and the coefficient's name in a certificate.
            let mut rows: Vec<(String, Value, usize, String)> = Vec::new();
            let axes = ["x", "y", "z"];
            for (i, a) in axes.iter().enumerate() {
                rows.push((
                    format!("scale factor {a} (ppm)"),
                    r.scale_factor_error_ppm[i],
                    2,
                    Slot::ScaleFactor(i).name(),
                ));
            }
            for i in 0..3 {
                for j in 0..3 {
                    if i != j {
                        rows.push((
                            format!("misalignment {}{} (\")", axes[i], axes[j]),
                            r.misalignment_arcsec[i][j],
                            3,
                            Slot::Misalignment(i, j).name(),
                        ));
                    }
                }
            }
            for (i, a) in axes.iter().enumerate() {
                rows.push((
                    format!("bias {a} (deg/h)"),
                    r.bias_deg_h[i],
                    4,
                    Slot::Bias(i).name(),
                ));
            }
            rows.push((
                "clock offset (us)".into(),
                r.time_offset_us,
                3,
                Slot::TimeOffset.name(),
            ));
            // The further terms the report holds (absent when not estimated).
            for slot in Slot::all() {
                let digits = match slot {
                    Slot::Asymmetry(_) => 1,
                    Slot::NonlinearityQuadratic(_) | Slot::GSquared(..) => 3,
                    Slot::NonlinearityCubic(_) => 5,
                    _ => continue,
                };
                if let Some(v) = slot.value(r) {
                    rows.push((
                        format!("{} ({})", slot.label(), slot.unit()),
                        v,
                        digits,
                        slot.name(),
                    ));
                }
            }
            let cert = track.certificate.as_ref();
            if let Some(c) = cert {
                let verdict = c.verdict.map_or("NOT JUDGED", |v| v.word());
                let against = c
                    .spec
                    .as_ref()
                    .map_or_else(|| "no specification".to_owned(), |s| format!("against {s}"));
                let colour = match c.verdict {
                    Some(gyrocal_certificate::spec::Verdict::Pass) => {
                        egui::Color32::from_rgb(30, 140, 60)
                    }
                    Some(gyrocal_certificate::spec::Verdict::Fail) => ui.visuals().error_fg_color,
                    Some(gyrocal_certificate::spec::Verdict::Indeterminate) => {
                        ui.visuals().warn_fg_color
                    }
                    None => ui.visuals().text_color(),
                };
                ui.colored_label(colour, format!("certificate: {verdict} ({against})"));
            }
            egui::Grid::new("budget grid")
                .striped(true)
                .num_columns(4 + SOURCES.len() + if cert.is_some() { 2 } else { 0 })
                .show(ui, |ui| {
                    ui.label("");
                    ui.label("value");
                    ui.label("statistical");
                    for (_, short) in SOURCES {
                        ui.label(short);
                    }
                    ui.label("reference");
                    ui.label("total");
                    if cert.is_some() {
                        ui.label("U (k = 2)");
                        ui.label("verdict");
                    }
                    ui.end_row();
                    for (label, v, d, name) in &rows {
                        let d = *d;
                        ui.label(label.as_str());
                        ui.label(format!("{:+.d$}", v.value));
                        ui.label(format!("{:.d$}", v.std));
                        for (source, _) in SOURCES {
                            let cell = match share(v, source) {
                                Some(x) => format!("{x:.d$}"),
                                None if source == "spot frames" => "-".to_owned(),
                                None => "exact".to_owned(),
                            };
                            ui.label(cell);
                        }
                        let opt = |x: Option<f64>| {
                            x.map_or_else(|| "-".to_owned(), |x| format!("{x:.d$}"))
                        };
                        ui.label(opt(v.std_reference));
                        ui.label(opt(v.std_total));
                        if let Some(c) = cert {
                            let row = c.coefficients.iter().find(|k| &k.name == name);
                            ui.label(opt(row.map(|k| k.expanded_uncertainty)));
                            let verdict = row.and_then(|k| k.verdict);
                            ui.label(verdict.map_or("-", |v| v.word()));
                            drawn.judged += usize::from(verdict.is_some());
                        }
                        ui.end_row();
                        drawn.rows += 1;
                    }
                });
            for e in &b.exact {
                ui.label(format!("taken as exact: {e}"));
            }
            if b.frames_held > 0 {
                ui.colored_label(
                    ui.visuals().warn_fg_color,
                    format!(
                        "{} frame poses kept their nominal value under a moved reference \
                         parameter (over {} frames)",
                        b.frames_held, b.frames
                    ),
                );
            }
        });
    drawn
}
