//! The reference's uncertainty budget across commands: `calibrate-gyro --cameras DIR` with a
//! directory from `gyrocal run` (or `calibrate-rig`) makes the self-calibration's budget from
//! its `rig-adjustment.json`, the same as the run's, instead of taking the cameras as exact.

use std::path::Path;
use std::process::{Command, Output};

fn gyrocal() -> Command {
    Command::new(env!("CARGO_BIN_EXE_gyrocal"))
}

fn ok(out: &Output, what: &str) {
    assert!(
        out.status.success(),
        "{what}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The demo's clocks are near: search the offset within half a second (as the other tests).
const NEAR_CLOCKS: [&str; 4] = [
    "--max-time-offset-s",
    "0.5",
    "--terms",
    "K,bias,time_offset",
];

/// A one-second demo's recording, rig and results, kept in a temporary directory.
fn kept_demo() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    ok(
        &gyrocal()
            .args(["demo", "--duration-s", "1", "--quiet"])
            .args(NEAR_CLOCKS)
            .arg("--keep")
            .arg(dir.path())
            .output()
            .unwrap(),
        "demo",
    );
    dir
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
}

#[test]
fn calibrate_gyro_with_a_self_calibrated_directory_makes_the_runs_budget() {
    let dir = kept_demo();
    let d = dir.path();
    let rig = d.join("demo.rig.toml");
    let rec = d.join("demo.mcap");
    ok(
        &gyrocal()
            .arg("run")
            .arg(&rig)
            .arg(&rec)
            .arg("-o")
            .arg(d.join("run"))
            .arg("--quiet")
            .args(NEAR_CLOCKS)
            .args(["--certificate", "--unit-serial", "SN 7"])
            .output()
            .unwrap(),
        "run",
    );
    let run = json(&d.join("run/gyro.json"));
    // The run's certificate names the recording and the rig by their hashes.
    let html = std::fs::read_to_string(d.join("run/certificate.html")).unwrap();
    for needle in [
        "SN 7",
        "demo.mcap",
        "demo.rig.toml",
        "SHA-256",
        "spot frames",
    ] {
        assert!(
            html.contains(needle),
            "the run's certificate lacks {needle}"
        );
    }
    assert_eq!(
        json(&d.join("run/certificate.json"))["verdict"],
        serde_json::Value::Null
    );
    let sources = &run["report"]["budget"]["sources"];
    assert!(
        sources
            .as_array()
            .unwrap()
            .iter()
            .any(|s| s == "spot frames"),
        "{sources}"
    );

    // The run's attitude and its cameras: the same budget, to the last bit.
    let from_attitude = d.join("from-attitude.json");
    ok(
        &gyrocal()
            .arg("calibrate-gyro")
            .arg(&rig)
            .arg(&rec)
            .arg("--attitude")
            .arg(d.join("run/attitude.mcap"))
            .arg("--cameras")
            .arg(d.join("run"))
            .arg("-o")
            .arg(&from_attitude)
            .arg("--quiet")
            .args(NEAR_CLOCKS)
            .output()
            .unwrap(),
        "calibrate-gyro --attitude",
    );
    let again = json(&from_attitude);
    assert_eq!(again["report"], run["report"]);
    assert_eq!(again["budget_std"], run["budget_std"]);

    // The attitude computed again from the images with the adjusted cameras and beams: the
    // same budget's sources, nothing taken as exact for lack of a calibration record, and the
    // same standard deviations to the attitude's rounding in the attitude file.
    let from_images = d.join("from-images.json");
    let out = gyrocal()
        .arg("calibrate-gyro")
        .arg(&rig)
        .arg(&rec)
        .arg("--cameras")
        .arg(d.join("run"))
        .arg("-o")
        .arg(&from_images)
        .arg("--quiet")
        .args(NEAR_CLOCKS)
        .output()
        .unwrap();
    ok(&out, "calibrate-gyro");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("spot frames"), "{text}");
    assert!(!text.contains("no calibration record"), "{text}");
    let images = json(&from_images);
    assert_eq!(images["report"]["budget"]["sources"], *sources);
    assert_eq!(
        images["report"]["budget"]["exact"],
        run["report"]["budget"]["exact"]
    );
    for i in 0..3 {
        let std = |v: &serde_json::Value| {
            v["report"]["scale_factor_error_ppm"][i]["std_reference"]
                .as_f64()
                .unwrap()
        };
        let (a, b) = (std(&images), std(&run));
        assert!((a / b - 1.0).abs() < 0.02, "axis {i}: {a} vs {b}");
    }
}

#[test]
fn a_broken_or_foreign_adjustment_is_named() {
    let dir = kept_demo();
    let d = dir.path();
    // A directory of camera files with a rig-adjustment.json that is not one.
    let cams = d.join("cams");
    std::fs::create_dir(&cams).unwrap();
    for id in ["cam1", "cam2", "cam3", "cam4"] {
        std::fs::copy(
            d.join(format!("{id}.json")),
            cams.join(format!("{id}.json")),
        )
        .unwrap();
    }
    let calibrate = || {
        gyrocal()
            .arg("calibrate-gyro")
            .arg(d.join("demo.rig.toml"))
            .arg(d.join("demo.mcap"))
            .arg("--cameras")
            .arg(&cams)
            .arg("--quiet")
            .args(NEAR_CLOCKS)
            .output()
            .unwrap()
    };
    std::fs::write(cams.join("rig-adjustment.json"), "{\"format\": 3}").unwrap();
    let out = calibrate();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("rig-adjustment.json") && err.contains("not a rig adjustment"),
        "{err}"
    );
    // One from an older gyrocal, without the budget's reference.
    let cameras: Vec<serde_json::Value> = ["cam1", "cam2", "cam3", "cam4"]
        .iter()
        .map(|id| {
            serde_json::json!({
                "id": id,
                "camera": json(&cams.join(format!("{id}.json")))["camera"],
            })
        })
        .collect();
    let older = serde_json::json!({
        "format": "gyrocal-rig-adjustment-1",
        "cameras": cameras,
    });
    std::fs::write(cams.join("rig-adjustment.json"), older.to_string()).unwrap();
    let out = calibrate();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("no budget_reference"), "{err}");
    // The demo's own adjustment with a camera file from elsewhere (moved by a micrometre).
    std::fs::copy(
        d.join("rig-adjustment.json"),
        cams.join("rig-adjustment.json"),
    )
    .unwrap();
    let mut cam2 = json(&cams.join("cam2.json"));
    let f = cam2["camera"]["f_mm"].as_f64().unwrap();
    cam2["camera"]["f_mm"] = serde_json::json!(f + 1e-3);
    std::fs::write(cams.join("cam2.json"), cam2.to_string()).unwrap();
    let out = calibrate();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("camera cam2") && err.contains("different runs"),
        "{err}"
    );
}
