//! The certificate's HTML: one file, inline style, plots embedded (PNG as data URIs, the
//! attitude as inline SVG), a Content Security Policy that forbids every other source, and a
//! print style for A4.

use crate::{COVERAGE_K, Certificate, FileId};
use base64::Engine as _;
use gyrocal_core::gyro::AttitudeSample;
use gyrocal_core::rotation::euler::matrix_to_euler;
use std::fmt::Write as _;

/// Text made safe for HTML.
fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// A number with `sig` significant digits, no exponent for everyday magnitudes.
fn num(v: f64, sig: usize) -> String {
    if !v.is_finite() {
        return "-".into();
    }
    if v == 0.0 {
        return "0".into();
    }
    let mag = v.abs().log10().floor() as i32;
    if !(-4..6).contains(&mag) {
        return format!("{v:.*e}", sig.saturating_sub(1));
    }
    let decimals = (sig as i32 - 1 - mag).max(0) as usize;
    format!("{v:.decimals$}")
}

/// A value and its uncertainties as a metrologist writes them: the uncertainties to two
/// significant digits, the value to the same decimal place (GUM 7.2.6).
fn rounded(value: f64, u: f64, big_u: f64) -> [String; 3] {
    if !(big_u.is_finite() && big_u > 0.0) {
        return [num(value, 6), num(u, 2), num(big_u, 2)];
    }
    // Rounded at the second significant digit of `of`.
    let round = |v: f64, of: f64| {
        let place = 1 - of.log10().floor() as i32;
        if place > 0 {
            format!("{v:.*}", place as usize)
        } else {
            let scale = 10f64.powi(place);
            format!("{:.0}", (v * scale).round() / scale)
        }
    };
    let u_shown = if u.is_finite() && u > 0.0 {
        round(u, u)
    } else {
        num(u, 2)
    };
    [round(value, big_u), u_shown, round(big_u, big_u)]
}

const STYLE: &str = r#"
body { font-family: "DejaVu Sans", "Helvetica Neue", Arial, sans-serif; color: #1a1a1a;
       margin: 2em auto; max-width: 60em; line-height: 1.35; font-size: 10.5pt; }
h1 { font-size: 18pt; margin: 0 0 0.2em 0; }
h2 { font-size: 12.5pt; border-bottom: 1px solid #999; margin-top: 1.4em; }
table { border-collapse: collapse; width: 100%; margin: 0.4em 0; }
th, td { border: 1px solid #bbb; padding: 0.2em 0.45em; vertical-align: top; }
th { background: #eee; text-align: left; }
td.n { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
.verdict { font-size: 15pt; font-weight: bold; padding: 0.4em 0.8em; display: inline-block;
           border: 2px solid; margin: 0.4em 0; }
.pass { color: #0a6b2a; } .fail { color: #a40e0e; } .indeterminate { color: #8a5a00; }
.none { color: #555; }
.kv th { width: 14em; }
.warn li { color: #7a4a00; }
figure { margin: 0.8em 0; page-break-inside: avoid; }
figure img, figure svg { width: 100%; height: auto; border: 1px solid #ccc; }
figcaption { font-size: 9pt; color: #444; }
.small { font-size: 9pt; color: #444; }
code { font-size: 9pt; }
@page { size: A4; margin: 14mm; }
@media print { body { margin: 0; max-width: none; font-size: 9.5pt; }
               table { font-size: 8.5pt; } h2 { page-break-after: avoid; }
               tr { page-break-inside: avoid; } }
"#;

fn file_row(out: &mut String, what: &str, f: Option<&FileId>) {
    let _ = match f {
        Some(f) => write!(
            out,
            "<tr><th>{what}</th><td><code>{}</code>, {} bytes<br>SHA-256 <code>{}</code></td></tr>",
            esc(&f.path.display().to_string()),
            f.bytes,
            f.sha256
        ),
        None => write!(out, "<tr><th>{what}</th><td>not identified</td></tr>"),
    };
}

fn verdict_class(v: Option<crate::spec::Verdict>) -> (&'static str, &'static str) {
    match v {
        Some(v) => (
            v.word(),
            match v {
                crate::spec::Verdict::Pass => "pass",
                crate::spec::Verdict::Fail => "fail",
                crate::spec::Verdict::Indeterminate => "indeterminate",
            },
        ),
        None => ("NOT JUDGED", "none"),
    }
}

/// Renders the certificate.
pub(crate) fn render(c: &Certificate) -> String {
    let mut o = String::with_capacity(1 << 16);
    let u = &c.unit;
    let title = match (&u.model, &u.serial) {
        (Some(m), Some(s)) => format!("{m}, serial {s}"),
        (Some(m), None) => m.clone(),
        (None, Some(s)) => format!("serial {s}"),
        (None, None) => "gyro".into(),
    };
    let _ = write!(
        o,
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\n\
         <meta http-equiv=\"Content-Security-Policy\" content=\"default-src 'none'; \
         img-src data:; style-src 'unsafe-inline'\">\n\
         <title>Calibration certificate: {}</title>\n<style>{STYLE}</style></head><body>\n",
        esc(&title)
    );
    let _ = write!(
        o,
        "<h1>Gyro calibration certificate</h1>\n<p>{}</p>\n",
        esc(&title)
    );
    let (word, class) = verdict_class(c.verdict);
    let against = match &c.spec {
        Some((name, path)) => format!(
            "against {}",
            esc(&name.clone().unwrap_or_else(|| path.display().to_string()))
        ),
        None => "no specification given".into(),
    };
    let _ = writeln!(
        o,
        "<div class=\"verdict {class}\" id=\"verdict\">{word}</div> <span>{against}</span>"
    );

    // The unit.
    o.push_str("<h2>The unit</h2>\n<table class=\"kv\">\n");
    let mut row = |k: &str, v: Option<String>| {
        let _ = writeln!(
            o,
            "<tr><th>{k}</th><td>{}</td></tr>",
            v.map_or_else(|| "not stated".into(), |v| esc(&v))
        );
    };
    row("Model", u.model.clone());
    row("Serial number", u.serial.clone());
    row("Customer", u.customer.clone());
    row("Operator", u.operator.clone());
    row("Date", u.date.clone());
    row("Temperature", u.temperature_c.map(|t| format!("{t} °C")));
    if u.notes.is_some() {
        row("Notes", u.notes.clone());
    }
    o.push_str("</table>\n");

    // The reference.
    let r = &c.reference;
    o.push_str("<h2>The reference</h2>\n<p>The model's attitude from four laser spots on two screens seen by four cameras calibrated by Tsai's method (Chen et al., 2007), compared with the gyro's output in the attitude domain.</p>\n<table class=\"kv\">\n");
    let _ = writeln!(o, "<tr><th>Software</th><td>{}</td></tr>", esc(&c.software));
    let _ = writeln!(
        o,
        "<tr><th>Results</th><td><code>{}</code></td></tr>",
        esc(&c.results_dir.display().to_string())
    );
    if let Some(n) = &r.rig_name {
        let _ = writeln!(o, "<tr><th>Rig</th><td>{}</td></tr>", esc(n));
    }
    file_row(&mut o, "Rig file", r.rig_file.as_ref());
    if let Some(m) = r.markers {
        let survey = match r.marker_sigma_mm {
            Some(s) => format!("{m} surveyed markers, {s} mm per coordinate (1 sigma)"),
            None => format!("{m} surveyed markers, no survey uncertainty stated"),
        };
        let _ = writeln!(
            o,
            "<tr><th>Marker survey</th><td>{}</td></tr>",
            esc(&survey)
        );
    }
    file_row(&mut o, "Recording", r.recording.as_ref());
    let sc = match &r.self_calibration {
        Some(s) => format!(
            "bundle adjustment of the cameras, markers, screens and beams over {} spot frames: \
             chi-square {} on {} degrees of freedom, {} markers contradicted by the images, {} \
             outlier spots",
            s.frames,
            num(s.cost, 4),
            s.degrees_of_freedom,
            s.markers_disagreeing.len(),
            s.outlier_spots
        ),
        None => "none: each camera calibrated from its own markers".into(),
    };
    let _ = writeln!(o, "<tr><th>Self-calibration</th><td>{}</td></tr>", esc(&sc));
    let sources = if r.budget_sources.is_empty() {
        "none (no budget)".to_owned()
    } else {
        r.budget_sources.join(", ")
    };
    let _ = writeln!(
        o,
        "<tr><th>Reference errors in the budget</th><td>{}</td></tr>",
        esc(&sources)
    );
    if !r.exact.is_empty() {
        let _ = writeln!(
            o,
            "<tr><th>Taken as exact</th><td>{}</td></tr>",
            esc(&r.exact.join("; "))
        );
    }
    o.push_str("</table>\n");

    // The coefficients.
    let _ = write!(
        o,
        "<h2>Results</h2>\n<p class=\"small\">u: combined standard uncertainty (the fit's \
         statistics and the reference's errors together). U = {COVERAGE_K} u: expanded \
         uncertainty, coverage factor k = {COVERAGE_K} (about 95 % for a normal distribution). \
         The budget gives each source's standard uncertainty alone.</p>\n"
    );
    o.push_str("<table id=\"coefficients\"><tr><th>Coefficient</th><th>Value</th><th>u</th><th>U (k = 2)</th><th>Unit</th><th>Budget (standard uncertainty by source)</th><th>Limit</th><th>Verdict</th></tr>\n");
    for k in &c.coefficients {
        let budget = match &k.value.budget {
            Some(b) => {
                let mut parts = vec![format!("statistical {}", num(b.statistical, 2))];
                for (name, v) in [
                    ("camera calibration", b.camera_calibration),
                    ("marker survey", b.marker_survey),
                    ("beam angles", b.beam_angles),
                    ("spot frames", b.spot_frames),
                ] {
                    if let Some(v) = v {
                        parts.push(format!("{name} {}", num(v, 2)));
                    }
                }
                parts.join("; ")
            }
            None => "statistical only (no budget)".into(),
        };
        let shown = rounded(k.value.value, k.standard, k.expanded());
        let (limit, verdict) = match &k.judged {
            Some((l, v)) => {
                let (w, class) = verdict_class(Some(*v));
                (
                    esc(&l.describe()),
                    format!("<span class=\"{class}\">{w}</span>"),
                )
            }
            None => ("-".into(), "-".into()),
        };
        let _ = writeln!(
            o,
            "<tr data-name=\"{}\"><td>{}<br><code class=\"small\">{}</code></td><td class=\"n\">{}</td><td class=\"n\">{}</td><td class=\"n\">{}</td><td>{}</td><td class=\"small\">{}</td><td class=\"small\">{}</td><td>{}</td></tr>",
            esc(&k.name),
            esc(&k.label),
            esc(&k.name),
            shown[0],
            shown[1],
            shown[2],
            k.unit,
            esc(&budget),
            limit,
            verdict
        );
    }
    o.push_str("</table>\n");
    if c.spec.is_some() {
        o.push_str("<p class=\"small\" id=\"decision-rule\">Decision rule: guarded acceptance (ILAC-G8:2019), guard band equal to the expanded uncertainty U. PASS: the value lies inside the limits by at least U. FAIL: it lies outside them by more than U. INDETERMINATE: within U of a limit, on either side. The unit passes when every limited coefficient passes, fails when any fails, and is indeterminate otherwise.</p>\n");
    }

    // Noise and checks.
    let ch = &c.checks;
    o.push_str("<h2>Noise and checks</h2>\n<table class=\"kv\">\n");
    if let Some(arw) = ch.arw_deg_sqrt_h {
        let s: Vec<String> = arw
            .iter()
            .zip(["x", "y", "z"])
            .map(|(v, a)| {
                format!(
                    "{a} {}",
                    v.map_or_else(|| "not resolved".into(), |v| num(v, 3))
                )
            })
            .collect();
        let _ = writeln!(
            o,
            "<tr><th>Angle random walk (deg/&#8730;h)</th><td>{} (from the residuals' Allan deviation; no uncertainty stated)</td></tr>",
            esc(&s.join(", "))
        );
    }
    let _ = write!(
        o,
        "<tr><th>Rate noise</th><td>{}</td></tr>\n<tr><th>Residual RMS</th><td>{} arcsec</td></tr>\n<tr><th>Chi-square per degree of freedom</th><td>{}</td></tr>\n",
        esc(&ch.rate_noise.replace('_', " ")),
        num(ch.residual_rms_arcsec, 3),
        num(ch.chi2_per_dof, 3)
    );
    if let Some((a, b)) = ch.holdout_arcsec {
        let _ = writeln!(
            o,
            "<tr><th>Hold-out check</th><td>residual RMS {} arcsec on the fitted 70 % of the record, {} arcsec on the held-out 30 %</td></tr>",
            num(a, 3),
            num(b, 3)
        );
    }
    if let Some(r) = &ch.motion_range {
        let axes = ["x", "y", "z"];
        let span = |a: &[[f64; 2]; 3], scale: f64, d: usize| {
            (0..3)
                .map(|i| {
                    format!(
                        "{} {} to {}",
                        axes[i],
                        num(a[i][0] * scale, d),
                        num(a[i][1] * scale, d)
                    )
                })
                .collect::<Vec<_>>()
                .join(", ")
        };
        let _ = writeln!(
            o,
            "<tr><th>Range covered</th><td>body rate {} deg/s; specific force {} g: the coefficients hold over this range</td></tr>",
            esc(&span(&r.rate_rad_s, 180.0 / std::f64::consts::PI, 3)),
            esc(&span(
                &r.force_m_s2,
                1.0 / gyrocal_core::gyro::STANDARD_GRAVITY,
                3
            ))
        );
    }
    if let Some((w, holds)) = ch.linearity {
        let _ = writeln!(
            o,
            "<tr><th>Linearity check</th><td>worst rise ratio {} over one standard deviation: {}</td></tr>",
            num(w, 3),
            if holds {
                "the uncertainties hold"
            } else {
                "the uncertainties are approximate"
            }
        );
    }
    o.push_str("</table>\n");

    // Warnings.
    o.push_str("<h2>Warnings</h2>\n");
    if c.warnings.is_empty() {
        o.push_str("<p>None.</p>\n");
    } else {
        o.push_str("<ul class=\"warn\" id=\"warnings\">\n");
        for w in &c.warnings {
            let _ = writeln!(o, "<li>{}</li>", esc(w));
        }
        o.push_str("</ul>\n");
    }

    // Plots.
    o.push_str("<h2>Evidence</h2>\n");
    if let Some(svg) = &c.attitude_svg {
        let _ = writeln!(
            o,
            "<figure>{svg}<figcaption>The model's attitude measured by the optical reference (yaw, pitch, roll, eq. 2).</figcaption></figure>"
        );
    }
    let b64 = base64::engine::general_purpose::STANDARD;
    for (title, png) in &c.plots {
        let _ = writeln!(
            o,
            "<figure><img alt=\"{t}\" src=\"data:image/png;base64,{}\"><figcaption>{t}</figcaption></figure>",
            b64.encode(png),
            t = esc(title)
        );
    }
    let _ = write!(
        o,
        "<p class=\"small\">Issued by {} from the results in <code>{}</code>.</p>\n</body></html>\n",
        esc(&c.software),
        esc(&c.results_dir.display().to_string())
    );
    o
}

/// The attitude's yaw, pitch and roll against time as an inline SVG (at most 1500 points per
/// line).
pub(crate) fn attitude_svg(samples: &[AttitudeSample]) -> String {
    let (w, h, left, right, top, bottom) = (900.0, 300.0, 60.0, 90.0, 12.0, 34.0);
    let step = (samples.len() / 1500).max(1);
    let pts: Vec<(f64, [f64; 3])> = samples
        .iter()
        .step_by(step)
        .map(|s| {
            let (y, p, r) = matrix_to_euler(&s.matrix);
            (s.t_s, [y, p, r].map(f64::to_degrees))
        })
        .collect();
    let mut svg = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" viewBox=\"0 0 {w} {h}\" role=\"img\" aria-label=\"attitude\">"
    );
    if pts.is_empty() {
        svg.push_str("<text x=\"20\" y=\"40\">no posed frame</text></svg>");
        return svg;
    }
    let (t0, t1) = (pts[0].0, pts[pts.len() - 1].0.max(pts[0].0 + 1e-9));
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for (_, a) in &pts {
        for v in a {
            lo = lo.min(*v);
            hi = hi.max(*v);
        }
    }
    if hi - lo < 1e-6 {
        lo -= 1.0;
        hi += 1.0;
    }
    let x = |t: f64| left + (t - t0) / (t1 - t0) * (w - left - right);
    let y = |v: f64| top + (hi - v) / (hi - lo) * (h - top - bottom);
    let _ = write!(
        svg,
        "<rect x=\"{left}\" y=\"{top}\" width=\"{}\" height=\"{}\" fill=\"none\" stroke=\"#999\"/>",
        w - left - right,
        h - top - bottom
    );
    for (i, v) in [lo, 0.5 * (lo + hi), hi].iter().enumerate() {
        let _ = write!(
            svg,
            "<text x=\"{}\" y=\"{}\" font-size=\"11\" text-anchor=\"end\">{}</text>",
            left - 4.0,
            y(*v) + if i == 2 { 9.0 } else { 3.0 },
            num(*v, 3)
        );
    }
    let _ = write!(
        svg,
        "<text x=\"{}\" y=\"{}\" font-size=\"11\">0 s</text><text x=\"{}\" y=\"{}\" font-size=\"11\" text-anchor=\"end\">{} s</text><text x=\"14\" y=\"{}\" font-size=\"11\" transform=\"rotate(-90 14 {})\">deg</text>",
        left,
        h - bottom + 14.0,
        w - right,
        h - bottom + 14.0,
        num(t1 - t0, 3),
        h / 2.0,
        h / 2.0
    );
    for (k, (name, colour)) in [
        ("yaw", "#c0392b"),
        ("pitch", "#2471a3"),
        ("roll", "#1e8449"),
    ]
    .iter()
    .enumerate()
    {
        let mut d = String::new();
        for (i, (t, a)) in pts.iter().enumerate() {
            let _ = write!(
                d,
                "{}{:.1},{:.1}",
                if i == 0 { "M" } else { " L" },
                x(*t),
                y(a[k])
            );
        }
        let _ = write!(
            svg,
            "<path d=\"{d}\" fill=\"none\" stroke=\"{colour}\" stroke-width=\"1.2\"/><text x=\"{}\" y=\"{}\" font-size=\"12\" fill=\"{colour}\">{name}</text>",
            w - right + 8.0,
            top + 16.0 + 16.0 * k as f64
        );
    }
    svg.push_str("</svg>");
    svg
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_read_well_and_text_is_escaped() {
        assert_eq!(num(259.63709, 6), "259.637");
        assert_eq!(num(0.0123456, 3), "0.0123");
        assert_eq!(num(12285.4487, 6), "12285.4");
        assert_eq!(num(1.5e-7, 3), "1.50e-7");
        assert_eq!(num(f64::NAN, 3), "-");
        assert_eq!(esc("<a & \"b\">"), "&lt;a &amp; &quot;b&quot;&gt;");
        assert_eq!(rounded(259.63709, 62.3, 124.6), ["260", "62", "120"]);
        assert_eq!(rounded(259.63709, 1.234, 2.468), ["259.6", "1.2", "2.5"]);
        assert_eq!(
            rounded(0.0123456, 0.00041, 0.00082),
            ["0.01235", "0.00041", "0.00082"]
        );
    }
}
