//! `gyrocal certificate` and `demo --certificate`: the certificate of a simulated unit, judged
//! against a specification with a limit it fails, one it meets and one inside the guard band;
//! malformed unit and specification files named by field; outputs never replaced silently.

use std::path::Path;
use std::process::{Command, Output};

fn gyrocal() -> Command {
    Command::new(env!("CARGO_BIN_EXE_gyrocal"))
}

fn ok(out: &Output, what: &str) -> String {
    assert!(
        out.status.success(),
        "{what}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn err(out: &Output) -> String {
    assert!(
        !out.status.success(),
        "succeeded: {}",
        String::from_utf8_lossy(&out.stdout)
    );
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// The demo's clocks are near: search the offset within half a second (as the other tests).
const NEAR_CLOCKS: [&str; 4] = [
    "--max-time-offset-s",
    "0.5",
    "--terms",
    "K,bias,time_offset",
];

fn certificate(dir: &Path, out: &Path, extra: &[&str]) -> Output {
    gyrocal()
        .arg("certificate")
        .arg(dir)
        .arg("-o")
        .arg(out)
        .args(["--recording"])
        .arg(dir.join("demo.mcap"))
        .arg("--rig")
        .arg(dir.join("demo.rig.toml"))
        .args(extra)
        .output()
        .unwrap()
}

#[test]
fn a_demo_certificate_is_judged_against_a_specification_by_its_guard_band() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("demo");
    let unit = tmp.path().join("unit.toml");
    std::fs::write(
        &unit,
        "model = \"XG-100\"\nserial = \"SN 0042\"\noperator = \"A. Lab\"\ntemperature_c = 23.1\n",
    )
    .unwrap();
    let text = ok(
        &gyrocal()
            .args(["demo", "--duration-s", "1", "--quiet"])
            .args(NEAR_CLOCKS)
            .arg("--certificate")
            .arg(&d)
            .arg("--unit")
            .arg(&unit)
            .args(["--date", "2026-12-24"])
            .output()
            .unwrap(),
        "demo --certificate",
    );
    assert!(text.contains("certificate.html"), "{text}");
    for f in [
        "certificate.html",
        "gyro.json",
        "allan.png",
        "residuals.png",
    ] {
        assert!(d.join(f).is_file(), "demo --certificate wrote no {f}");
    }
    let html = std::fs::read_to_string(d.join("certificate.html")).unwrap();
    for needle in [
        "XG-100",
        "SN 0042",
        "A. Lab",
        "2026-12-24",
        "23.1",
        "Content-Security-Policy",
        "NOT JUDGED",
        "SHA-256",
        "scale_factor_error_ppm.x",
        "camera calibration",
        "data:image/png;base64,",
        "<svg",
    ] {
        assert!(html.contains(needle), "the certificate lacks {needle}");
    }
    // Self-contained: nothing is fetched from anywhere.
    assert!(
        !html.contains("src=\"http") && !html.contains("href="),
        "an external reference"
    );

    // The values and expanded uncertainties, to place limits around.
    let out = d.join("plain.html");
    let json: serde_json::Value =
        serde_json::from_str(&ok(&certificate(&d, &out, &["--json"]), "certificate")).unwrap();
    assert_eq!(json["verdict"], serde_json::Value::Null);
    let row = |name: &str| {
        let r = json["coefficients"]
            .as_array()
            .unwrap()
            .iter()
            .find(|r| r["name"] == name)
            .unwrap_or_else(|| panic!("no {name} in {json}"));
        let (v, u) = (
            r["value"].as_f64().unwrap(),
            r["expanded_uncertainty"].as_f64().unwrap(),
        );
        assert!(u > 0.0, "{name}: U = {u}");
        (v, u)
    };
    let (sx, ux) = row("scale_factor_error_ppm.x");
    let (by, uy) = row("bias_deg_h.y");
    let (sz, uz) = row("scale_factor_error_ppm.z");
    let spec = tmp.path().join("spec.toml");
    std::fs::write(
        &spec,
        format!(
            "name = \"XG-100 sheet\"\n[limits]\n\
             \"scale_factor_error_ppm.x\" = {{ min = {}, max = {} }}\n\
             \"bias_deg_h.y\" = {{ min = {}, max = {} }}\n\
             \"scale_factor_error_ppm.z\" = {{ min = {}, max = {} }}\n",
            sx + 2.0 * ux,
            sx + 3.0 * ux,
            by - 3.0 * uy,
            by + 3.0 * uy,
            sz - 3.0 * uz,
            sz + 0.5 * uz,
        ),
    )
    .unwrap();
    let judged = d.join("judged.html");
    let json: serde_json::Value = serde_json::from_str(&ok(
        &certificate(&d, &judged, &["--json", "--spec", spec.to_str().unwrap()]),
        "certificate --spec",
    ))
    .unwrap();
    let verdict = |name: &str| {
        json["coefficients"]
            .as_array()
            .unwrap()
            .iter()
            .find(|r| r["name"] == name)
            .unwrap()["verdict"]
            .clone()
    };
    assert_eq!(verdict("scale_factor_error_ppm.x"), "fail");
    assert_eq!(verdict("bias_deg_h.y"), "pass");
    assert_eq!(verdict("scale_factor_error_ppm.z"), "indeterminate");
    assert_eq!(verdict("bias_deg_h.x"), serde_json::Value::Null);
    assert_eq!(json["verdict"], "fail");
    let html = std::fs::read_to_string(&judged).unwrap();
    assert!(html.contains("id=\"verdict\">FAIL") && html.contains("XG-100 sheet"));
    assert!(html.contains("ILAC-G8"), "the decision rule is stated");

    // Never over an existing certificate without --force.
    let before = std::fs::read(&judged).unwrap();
    let e = err(&certificate(&d, &judged, &[]));
    assert!(e.contains("already exists") && e.contains("--force"), "{e}");
    assert_eq!(std::fs::read(&judged).unwrap(), before);
    ok(
        &certificate(&d, &judged, &["--force"]),
        "certificate --force",
    );

    // Malformed files are named with their field.
    let bad = tmp.path().join("bad.toml");
    std::fs::write(&bad, "[limits]\n\"bias_deg_h.w\" = { max_abs = 1 }\n").unwrap();
    let e = err(&certificate(
        &d,
        &d.join("x.html"),
        &["--spec", bad.to_str().unwrap()],
    ));
    assert!(
        e.contains("bad.toml") && e.contains("limits.\"bias_deg_h.w\""),
        "{e}"
    );
    std::fs::write(&bad, "[limits]\n\"bias_deg_h.x\" = { max_abs = \"one\" }\n").unwrap();
    let e = err(&certificate(
        &d,
        &d.join("x.html"),
        &["--spec", bad.to_str().unwrap()],
    ));
    assert!(e.contains("bad.toml") && e.contains("max_abs"), "{e}");
    std::fs::write(&bad, "modle = \"XG\"\n").unwrap();
    let e = err(&certificate(
        &d,
        &d.join("x.html"),
        &["--unit", bad.to_str().unwrap()],
    ));
    assert!(e.contains("bad.toml") && e.contains("modle"), "{e}");
    assert!(!d.join("x.html").exists());

    // No browser on PATH: the PDF is a clear error naming what to install.
    let empty = tmp.path().join("no-browser");
    std::fs::create_dir(&empty).unwrap();
    let out = gyrocal()
        .arg("certificate")
        .arg(&d)
        .arg("-o")
        .arg(d.join("y.html"))
        .arg("--pdf")
        .arg(d.join("y.pdf"))
        .env("PATH", &empty)
        .output()
        .unwrap();
    let e = err(&out);
    assert!(
        e.contains("chromium") && e.contains("apt-get install chromium"),
        "{e}"
    );
    assert!(!d.join("y.pdf").exists() && !d.join("y.html").exists());
}

#[test]
fn the_rate_models_further_terms_are_certified_with_the_range_they_hold_over() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("demo");
    ok(
        &gyrocal()
            .args(["demo", "--duration-s", "2", "--quiet"])
            .args([
                "--max-time-offset-s",
                "0.5",
                "--terms",
                "K,bias,time_offset,asymmetry,nonlinearity",
            ])
            .arg("--certificate")
            .arg(&d)
            .output()
            .unwrap(),
        "demo --certificate with the further terms",
    );
    let spec = tmp.path().join("spec.toml");
    std::fs::write(
        &spec,
        "[limits]\n\"scale_factor_asymmetry_ppm\" = { max_abs = 1e9 }\n\
         \"nonlinearity_cubic_ppm_per_deg_s2.z\" = { max_abs = 1e-12 }\n",
    )
    .unwrap();
    let out = d.join("further.html");
    let json: serde_json::Value = serde_json::from_str(&ok(
        &certificate(&d, &out, &["--json", "--spec", spec.to_str().unwrap()]),
        "certificate",
    ))
    .unwrap();
    let rows = json["coefficients"].as_array().unwrap();
    let row = |name: &str| {
        rows.iter()
            .find(|r| r["name"] == name)
            .unwrap_or_else(|| panic!("no {name} in {json}"))
    };
    for axis in ["x", "y", "z"] {
        for name in [
            "scale_factor_asymmetry_ppm",
            "nonlinearity_quadratic_ppm_per_deg_s",
            "nonlinearity_cubic_ppm_per_deg_s2",
        ] {
            let r = row(&format!("{name}.{axis}"));
            assert!(r["expanded_uncertainty"].as_f64().unwrap() > 0.0, "{r}");
        }
        // A limit no calibration can miss passes; a limit of zero none can pass (its value
        // and U are not within it), whether it fails or is indeterminate.
        assert_eq!(
            row(&format!("scale_factor_asymmetry_ppm.{axis}"))["verdict"],
            "pass"
        );
    }
    let zero = &row("nonlinearity_cubic_ppm_per_deg_s2.z")["verdict"];
    assert!(zero == "fail" || zero == "indeterminate", "{zero}");
    assert_ne!(json["verdict"], "pass");
    assert!(
        !rows
            .iter()
            .any(|r| r["name"].as_str().unwrap().starts_with("g_squared"))
    );
    let html = std::fs::read_to_string(&out).unwrap();
    for needle in [
        "scale-factor asymmetry, x",
        "ppm/(deg/s)^2",
        "Range covered",
        "deg/s",
    ] {
        assert!(html.contains(needle), "the certificate lacks {needle}");
    }
}
