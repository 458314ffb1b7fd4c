//! The command line, run as a user would.

use gyrocal_test_support::data;
use std::path::PathBuf;
use std::process::Command;

fn gyrocal() -> Command {
    Command::new(env!("CARGO_BIN_EXE_gyrocal"))
}

#[test]
fn calibrate_camera_on_willson_data_json() {
    let out = gyrocal()
        .arg("calibrate-camera")
        .arg(data("willson-tsai/ncc_cd.dat"))
        .arg("--sensor")
        .arg(data("star-i.toml"))
        .arg("--json")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let f = v["camera"]["f_mm"].as_f64().unwrap();
    let sd = v["calibration"]["std"]["f"].as_f64().unwrap();
    assert!((f - 69.974574).abs() <= sd, "f {f} sd {sd}");
    assert!(v["calibration"]["stats"]["rms_px"].as_f64().unwrap() <= 0.08946);
    assert_eq!(
        v["calibration"]["residuals_px"].as_array().unwrap().len(),
        300
    );
    assert_eq!(v["calibration"]["variant"], "non-coplanar");
}

#[test]
fn sensor_flags_table_output_and_no_clobber() {
    let dir = tempfile::tempdir().unwrap();
    let out_path = dir.path().join("cam.json");
    let run = |force: bool| {
        let mut c = gyrocal();
        c.arg("calibrate-camera")
            .arg(data("willson-tsai/cc_cd.dat"));
        c.args([
            "--ncx", "576", "--nfx", "576", "--dx", "0.023", "--dy", "0.023", "--width", "576",
            "--height", "384",
        ]);
        c.args(["--cx", "258", "--cy", "204", "-o"]).arg(&out_path);
        if force {
            c.arg("--force");
        }
        c.output().unwrap()
    };
    let first = run(false);
    assert!(
        first.status.success(),
        "{}",
        String::from_utf8_lossy(&first.stderr)
    );
    let table = String::from_utf8_lossy(&first.stdout);
    assert!(
        table.contains("coplanar variant") && table.contains("Tz/f") && table.contains("fixed"),
        "{table}"
    );
    let written = std::fs::read_to_string(&out_path).unwrap();
    assert!(written.contains("gyrocal-camera/1"));
    let second = run(false);
    assert!(!second.status.success());
    assert!(String::from_utf8_lossy(&second.stderr).contains("--force"));
    assert_eq!(std::fs::read_to_string(&out_path).unwrap(), written);
    assert!(run(true).status.success());
}

#[test]
fn bad_inputs_give_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.dat");
    std::fs::write(&bad, "1 2 3 4 5\n1 2 3 4\n").unwrap();
    let cases: Vec<(Vec<std::ffi::OsString>, &str)> = vec![
        (
            vec![
                bad.clone().into(),
                "--sensor".into(),
                data("star-i.toml").into(),
            ],
            "bad.dat:2: expected 5 columns",
        ),
        (
            vec![data("willson-tsai/ncc_cd.dat").into()],
            "give the sensor constants",
        ),
        (
            vec![
                data("willson-tsai/ncc_cd.dat").into(),
                "--sensor".into(),
                data("star-i.toml").into(),
                "--fix".into(),
                "focal".into(),
            ],
            "unknown parameter `focal`",
        ),
        (
            vec![
                data("willson-tsai/cc_cd.dat").into(),
                "--sensor".into(),
                data("star-i.toml").into(),
                "--variant".into(),
                "non-coplanar".into(),
            ],
            "use the coplanar variant",
        ),
        (
            vec![
                data("willson-tsai/ncc_cd.dat").into(),
                "--sensor".into(),
                data("star-i.toml").into(),
                "--robust".into(),
                "l1:3".into(),
            ],
            "unknown loss",
        ),
        (
            vec![
                data("willson-tsai/ncc_cd.dat").into(),
                "--sensor".into(),
                "/nonexistent/s.toml".into(),
            ],
            "/nonexistent/s.toml",
        ),
    ];
    for (args, expect) in cases {
        let out = gyrocal()
            .arg("calibrate-camera")
            .args(&args)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} should fail");
        assert!(err.contains(expect), "{args:?}: {err}");
    }
}

#[test]
fn demo_runs_the_whole_pipeline_and_agrees_with_the_truth() {
    let dir = tempfile::tempdir().unwrap();
    let out = gyrocal()
        .args(["demo", "--json", "--duration-s", "3", "--keep"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    // Cameras: the 11 parameters' NSE summed over the four cameras is chi-square with 44
    // degrees of freedom when the covariances are right (99.9 % interval 20.2 to 80.1).
    let cams = v["cameras"].as_array().unwrap();
    assert_eq!(cams.len(), 4);
    let nse: f64 = cams
        .iter()
        .map(|c| c["check"]["nse"].as_f64().unwrap())
        .sum();
    assert!((20.2..80.1).contains(&nse), "camera NSE sum {nse}: {v}");
    // Attitude: every frame with all spots visible has a pose, none is invented or swapped,
    // and the mean NSE of the rotation is within 20 % of 3.
    let a = &v["attitude"];
    assert!(a["frames"].as_u64().unwrap() >= 100, "{a}");
    for k in ["missed", "invented", "swapped"] {
        assert_eq!(a[k].as_u64(), Some(0), "{k}: {a}");
    }
    for k in ["rotation_nse", "position_nse"] {
        let x = a[k].as_f64().unwrap();
        assert!((2.4..3.6).contains(&x), "{k} {x}");
    }
    // Gyro: the NSE of its 22 parameters within chi-square(22)'s 99.9 % range, the clock offset
    // to better than a tenth of the 10 ms frame period.
    let g = &v["gyro"];
    let nse = g["nse"].as_f64().unwrap();
    assert_eq!(g["parameters"], 22);
    assert!((6.9..48.3).contains(&nse), "gyro NSE {nse}");
    let dt = g["time_offset_error_us"].as_f64().unwrap();
    assert!(dt.abs() < 1000.0, "clock offset error {dt} us");
    assert!(
        g["report"]["report"]["scale_factor_error_ppm"][0]["std"]
            .as_f64()
            .unwrap()
            > 0.0
    );
    for f in [
        "demo.mcap",
        "demo.truth.json",
        "demo.rig.toml",
        "cam1.json",
        "demo.attitude.mcap",
        "demo.attitude.csv",
    ] {
        assert!(dir.path().join(f).exists(), "{f}");
    }
    // The kept directory is not overwritten without --force.
    let again = gyrocal()
        .args(["demo", "--duration-s", "0.1", "--keep"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("already exists"));
    // The rig and cameras it kept run through the commands a user would type.
    let att = gyrocal()
        .arg("attitude")
        .arg(dir.path().join("demo.rig.toml"))
        .arg(dir.path().join("demo.mcap"))
        .arg("--cameras")
        .arg(dir.path())
        .arg("-o")
        .arg(dir.path().join("again.mcap"))
        .args(["--json", "--threads", "1"])
        .output()
        .unwrap();
    assert!(
        att.status.success(),
        "{}",
        String::from_utf8_lossy(&att.stderr)
    );
    let s: serde_json::Value = serde_json::from_slice(&att.stdout).unwrap();
    assert_eq!(s["summary"]["posed"], v["pipeline"]["posed"]);
    // The whole chain by `run`, from the kept recording: cameras, attitude, gyro report.
    let run = gyrocal()
        .arg("run")
        .arg(dir.path().join("demo.rig.toml"))
        .arg(dir.path().join("demo.mcap"))
        .arg("-o")
        .arg(dir.path().join("run"))
        .args(["--json", "--quiet"])
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("run/gyro.json")).unwrap()).unwrap();
    let us = report["report"]["time_offset_us"]["value"]
        .as_f64()
        .unwrap();
    assert!((us - 12300.0).abs() < 1000.0, "{us}");
    // The fit's check of its linear regime, in the report and in the summary.
    let lin = &report["report"]["linearity"];
    let holds = lin["holds"].as_bool().unwrap();
    for key in ["least_determined", "time_offset"] {
        let rises = lin[key].as_array().unwrap();
        assert!(
            rises.len() == 2 && rises.iter().all(|r| r.as_f64().unwrap() > 0.0),
            "{lin}"
        );
    }
    // It names the least determined combination by its two heaviest parameters, and says what
    // fails exactly when it does not hold.
    let by = lin["least_determined_by"].as_array().unwrap();
    assert!(
        by.len() == 2
            && by
                .iter()
                .all(|p| gyrocal_core::gyro::PARAMETER_NAMES.contains(&p.as_str().unwrap()))
            && by[0] != by[1],
        "{lin}"
    );
    assert_eq!(lin["failure"].is_null(), holds, "{lin}");
    // Its plots next to the report decode at their sizes.
    let decoded = |p: PathBuf| {
        let img = image::open(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        (img.width(), img.height())
    };
    assert_eq!(decoded(dir.path().join("run/allan.png")), (1000, 700));
    assert_eq!(decoded(dir.path().join("run/residuals.png")), (1200, 900));
    // calibrate-gyro writes them with --plots, from the kept attitude, and refuses to replace
    // them without --force (before the fit).
    let plots = dir.path().join("plots");
    let calibrate = || {
        gyrocal()
            .arg("calibrate-gyro")
            .arg(dir.path().join("demo.rig.toml"))
            .arg(dir.path().join("demo.mcap"))
            .arg("--attitude")
            .arg(dir.path().join("demo.attitude.mcap"))
            .arg("--plots")
            .arg(&plots)
            .output()
            .unwrap()
    };
    let first = calibrate();
    assert!(
        first.status.success(),
        "{}",
        String::from_utf8_lossy(&first.stderr)
    );
    let text = String::from_utf8_lossy(&first.stdout);
    assert!(
        text.contains("allan.png") && text.contains("residuals.png"),
        "{text}"
    );
    let regime = if holds {
        "linearity: chi2 rises"
    } else {
        "outside its linear regime"
    };
    assert!(text.contains(regime), "{text}");
    if let Some(failure) = lin["failure"].as_str() {
        assert!(text.contains(failure), "{text}");
    }
    assert_eq!(decoded(plots.join("allan.png")), (1000, 700));
    assert_eq!(decoded(plots.join("residuals.png")), (1200, 900));
    let second = calibrate();
    assert!(!second.status.success());
    let err = String::from_utf8_lossy(&second.stderr);
    assert!(
        err.contains("allan.png") && err.contains("--force"),
        "{err}"
    );
    // One thread or all: the same CSV, byte for byte.
    let csv1 = std::fs::read(dir.path().join("again.csv")).unwrap();
    let csv0 = std::fs::read(dir.path().join("demo.attitude.csv")).unwrap();
    assert_eq!(csv0, csv1);
}

#[test]
fn attitude_names_missing_cameras_and_refuses_to_clobber() {
    let dir = tempfile::tempdir().unwrap();
    let sim = dir.path().join("s.mcap");
    let ok = gyrocal()
        .args([
            "simulate",
            "--bin",
            "2",
            "--duration-s",
            "0.1",
            "--rate-hz",
            "50",
        ])
        .args(["--frames-per-marker", "0", "-o"])
        .arg(&sim)
        .output()
        .unwrap();
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    let rig = dir.path().join("s.rig.toml");
    let out = dir.path().join("a.mcap");
    let no_cams = gyrocal()
        .arg("attitude")
        .arg(&rig)
        .arg(&sim)
        .arg("--cameras")
        .arg(dir.path().join("nowhere"))
        .arg("-o")
        .arg(&out)
        .output()
        .unwrap();
    assert!(!no_cams.status.success());
    let err = String::from_utf8_lossy(&no_cams.stderr);
    assert!(err.contains("cam1") && err.contains("nowhere"), "{err}");
    assert!(!out.exists());
    let run = |extra: &[&str]| {
        gyrocal()
            .arg("attitude")
            .arg(&rig)
            .arg(&sim)
            .arg("-o")
            .arg(&out)
            .args(extra)
            .output()
            .unwrap()
    };
    let first = run(&[]);
    assert!(
        first.status.success(),
        "{}",
        String::from_utf8_lossy(&first.stderr)
    );
    let text = String::from_utf8_lossy(&first.stdout);
    assert!(text.contains("5 frames: 5 with a pose"), "{text}");
    let csv = std::fs::read_to_string(dir.path().join("a.csv")).unwrap();
    assert_eq!(csv.lines().count(), 6, "{csv}");
    assert!(csv.starts_with("frame,stamp_ns,status,yaw_deg"));
    let before = std::fs::read(&out).unwrap();
    let second = run(&[]);
    assert!(!second.status.success());
    assert!(String::from_utf8_lossy(&second.stderr).contains("already exists"));
    assert_eq!(std::fs::read(&out).unwrap(), before);
    // A time range with no frame gives no pose, says so and fails.
    let none = run(&["--force", "--end-ns", "1"]);
    assert!(!none.status.success());
    assert!(String::from_utf8_lossy(&none.stderr).contains("no frame"));
    // A recording without the rig's camera topics names the topic, and writes nothing.
    let b = dir.path().join("b.mcap");
    let empty = gyrocal()
        .arg("attitude")
        .arg(&rig)
        .arg(data("ros2-mcap/rosbags_test_bag.mcap"))
        .arg("-o")
        .arg(&b)
        .output()
        .unwrap();
    assert!(!empty.status.success());
    assert!(String::from_utf8_lossy(&empty.stderr).contains("no topic \"/cam1/image\""));
    assert!(!b.exists() && !dir.path().join("b.csv").exists());
}

#[test]
fn uncertainty_prints_the_paper_numbers_and_writes_csv() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("map.csv");
    let out = gyrocal()
        .args(["uncertainty", "--trials", "200", "--grid", "3", "--csv"])
        .arg(&csv)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    let paper = text.lines().find(|l| l.starts_with("(a) paper")).unwrap();
    let nums: Vec<f64> = paper
        .split_whitespace()
        .rev()
        .take(3)
        .map(|t| t.parse().unwrap())
        .collect();
    // yaw, pitch, roll read back to front: the paper's 55", 39" and (printed as 5") 4.5".
    assert_eq!(
        format!("{:.0} {:.0} {:.1}", nums[2], nums[1], nums[0]),
        "55 39 4.5",
        "{paper}"
    );
    let map = std::fs::read_to_string(&csv).unwrap();
    assert_eq!(map.lines().count(), 1 + 27);
    assert!(map.starts_with("yaw_deg,pitch_deg,roll_deg,paper_partial_yaw_arcsec"));
    let json = gyrocal()
        .args(["uncertainty", "--trials", "0", "--grid", "2", "--json"])
        .output()
        .unwrap();
    let v: serde_json::Value = serde_json::from_slice(&json.stdout).unwrap();
    let crb = v["max"]["crb_screens_unknown_arcsec"][1].as_f64().unwrap();
    // Grid 2: the corners only, where the pitch bound is 19.9".
    assert!((crb - 19.9).abs() < 0.1, "{crb}");
    let bad = gyrocal()
        .args(["uncertainty", "--sigma-mm=-1"])
        .output()
        .unwrap();
    assert!(!bad.status.success() && String::from_utf8_lossy(&bad.stderr).contains("--sigma-mm"));
}

#[test]
fn inspect_reads_recordings_written_by_other_tools() {
    for name in [
        "rosbags_test_bag.mcap",
        "rosbag2_talker_zstd.mcap",
        "rosbag2_cdr_test.mcap",
    ] {
        let out = gyrocal()
            .arg("inspect")
            .arg(data(&format!("ros2-mcap/{name}")))
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{name}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let json = gyrocal()
            .arg("inspect")
            .arg(data(&format!("ros2-mcap/{name}")))
            .arg("--json")
            .output()
            .unwrap();
        let v: serde_json::Value = serde_json::from_slice(&json.stdout).unwrap();
        assert!(v.is_object(), "{name}");
    }
    let out = gyrocal()
        .arg("inspect")
        .arg(data("ros2-mcap/rosbags_test_bag.mcap"))
        .args(["--decode", "1"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("/test/sensor_msgs/imu") && text.contains("0.01"),
        "{text}"
    );
    // The image whose data is shorter than its header says is reported, and the run goes on.
    let all = format!("{text}{}", String::from_utf8_lossy(&out.stderr));
    assert!(all.contains("/test/sensor_msgs/image"), "{all}");
    // ... or stops at the first message that does not decode, naming it, if the user asks.
    let stop = gyrocal()
        .arg("inspect")
        .arg(data("ros2-mcap/rosbags_test_bag.mcap"))
        .args(["--decode", "1", "--on-error", "stop"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&stop.stderr);
    assert!(!stop.status.success(), "{err}");
    assert!(
        err.contains("topic /test/sensor_msgs/") && err.contains("message 0"),
        "{err}"
    );
    let missing = gyrocal()
        .args(["inspect", "/nonexistent/x.mcap"])
        .output()
        .unwrap();
    assert!(
        !missing.status.success()
            && String::from_utf8_lossy(&missing.stderr).contains("/nonexistent/x.mcap")
    );
}

#[test]
fn simulate_writes_a_recording_that_inspect_reads_and_never_clobbers() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("sim.mcap");
    let run = || {
        gyrocal()
            .arg("simulate")
            .arg("-o")
            .arg(&out)
            .args(["--duration-s", "0.05", "--bin", "8"])
            .output()
            .unwrap()
    };
    let first = run();
    assert!(
        first.status.success(),
        "{}",
        String::from_utf8_lossy(&first.stderr)
    );
    for f in ["sim.mcap", "sim.truth.json", "sim.rig.toml"] {
        assert!(dir.path().join(f).is_file(), "{f} missing");
    }
    let inspect = gyrocal()
        .arg("inspect")
        .arg(&out)
        .arg("--json")
        .output()
        .unwrap();
    assert!(inspect.status.success());
    let text = String::from_utf8_lossy(&inspect.stdout);
    assert!(
        text.contains("/cam1/image") && text.contains("/calibration/marker"),
        "{text}"
    );
    // What reading costs: the file's zstd chunks, a sample timed, a positive rate.
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let cost = &v["reading_cost"][0];
    assert_eq!(cost["compression"], "zstd", "{v}");
    assert!(cost["chunks"].as_u64().unwrap() >= 1);
    assert!(cost["chunks"].as_u64() <= cost["of_chunks"].as_u64());
    assert!(cost["records_bytes"].as_u64().unwrap() > 0);
    assert!(cost["records_bytes_per_s"].as_f64().unwrap() > 0.0);
    let plain = gyrocal().arg("inspect").arg(&out).output().unwrap();
    let plain = String::from_utf8_lossy(&plain.stdout);
    assert!(
        plain.contains("reading:   zstd:") && plain.contains("MB/s on one core"),
        "{plain}"
    );
    let before = std::fs::read(&out).unwrap();
    let second = run();
    assert!(
        !second.status.success() && String::from_utf8_lossy(&second.stderr).contains("--force")
    );
    assert_eq!(std::fs::read(&out).unwrap(), before);
}

#[test]
fn calibrate_cameras_recovers_the_simulated_cameras_from_rendered_images() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("sim.mcap");
    let sim = gyrocal()
        .arg("simulate")
        .arg("-o")
        .arg(&rec)
        .args(["--duration-s", "0.02", "--bin", "4"])
        .output()
        .unwrap();
    assert!(
        sim.status.success(),
        "{}",
        String::from_utf8_lossy(&sim.stderr)
    );
    let out_dir = dir.path().join("cams");
    std::fs::create_dir(&out_dir).unwrap();
    let out = gyrocal()
        .arg("calibrate-cameras")
        .arg(dir.path().join("sim.rig.toml"))
        .arg(&rec)
        .arg("-o")
        .arg(&out_dir)
        .arg("--json")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let cams = v["cameras"].as_array().unwrap();
    assert_eq!(cams.len(), 4);
    for c in cams {
        let id = c["camera_id"].as_str().unwrap();
        let truth: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(dir.path().join(format!("sim.{id}.json"))).unwrap(),
        )
        .unwrap();
        let f_true = truth["camera"]["f_mm"].as_f64().unwrap();
        let est = &c["camera"];
        let f = est["camera"]["f_mm"].as_f64().unwrap();
        let sd = est["calibration"]["std"]["f"].as_f64().unwrap();
        assert!(
            (f - f_true).abs() < 4.0 * sd,
            "{id}: f {f} vs {f_true}, sd {sd}"
        );
        assert!(
            est["calibration"]["n_points"].as_u64().unwrap() >= 30,
            "{id}"
        );
        assert!(out_dir.join(format!("{id}.json")).is_file());
    }
}

#[test]
fn calibrate_cameras_says_when_the_recording_has_no_marker_sequence() {
    let dir = tempfile::tempdir().unwrap();
    let out = gyrocal()
        .arg("calibrate-cameras")
        .arg(data("rigs/paper-with-cameras.toml"))
        .arg(data("ros2-mcap/rosbags_test_bag.mcap"))
        .arg("-o")
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("/calibration/marker"), "{err}");
    assert_eq!(
        std::fs::read_dir(dir.path()).unwrap().count(),
        0,
        "nothing is written on failure"
    );
}

/// The demo's rig file as a survey would give it: every marker off by a drawn 0.3 mm error,
/// `marker_sigma_mm = 0.3` stated, and marker `moved` off by 5 mm more along z.
fn surveyed_rig(text: &str, moved: u32) -> String {
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};
    let mut rng = rand::rngs::StdRng::seed_from_u64(3);
    let survey = Normal::new(0.0, 0.3).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    let mut out = Vec::new();
    let mut id = None;
    let mut i = 0;
    while i < lines.len() {
        let l = lines[i];
        if let Some(v) = l.strip_prefix("id = ") {
            id = v.parse::<u32>().ok();
        }
        if l == "world_mm = [" && id.is_some() {
            out.push(l.to_owned());
            for k in 0..3 {
                let v: f64 = lines[i + 1 + k]
                    .trim()
                    .trim_end_matches(',')
                    .parse()
                    .unwrap();
                let extra = if id == Some(moved) && k == 2 {
                    5.0
                } else {
                    0.0
                };
                out.push(format!("    {:?},", v + survey.sample(&mut rng) + extra));
            }
            i += 4;
            id = None;
            continue;
        }
        out.push(l.to_owned());
        if l.starts_with("name = ") {
            out.push("marker_sigma_mm = 0.3".to_owned());
        }
        i += 1;
    }
    out.join("\n")
}

#[test]
fn calibrate_rig_names_a_marker_whose_survey_is_5_mm_off() {
    let dir = tempfile::tempdir().unwrap();
    let demo = gyrocal()
        .arg("demo")
        .arg("--keep")
        .arg(dir.path())
        .args([
            "--bin",
            "2",
            "--duration-s",
            "2",
            "--rate-hz",
            "50",
            "--quiet",
            "--json",
        ])
        .output()
        .unwrap();
    assert!(
        demo.status.success(),
        "{}",
        String::from_utf8_lossy(&demo.stderr)
    );
    let rig = dir.path().join("surveyed.rig.toml");
    let text = std::fs::read_to_string(dir.path().join("demo.rig.toml")).unwrap();
    std::fs::write(&rig, surveyed_rig(&text, 117)).unwrap();
    let out_dir = dir.path().join("rig");
    let calibrate = || {
        gyrocal()
            .arg("calibrate-rig")
            .arg(&rig)
            .arg(dir.path().join("demo.mcap"))
            .arg("-o")
            .arg(&out_dir)
            .output()
            .unwrap()
    };
    let out = calibrate();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("marker 117: its survey disagrees with the images"),
        "{text}"
    );
    let adj: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out_dir.join("rig-adjustment.json")).unwrap())
            .unwrap();
    // That marker alone: the others' surveys agree with the images.
    assert_eq!(
        adj["markers_disagreeing"],
        serde_json::json!([117]),
        "{text}"
    );
    let n = adj["parameters"].as_array().unwrap().len();
    assert_eq!(adj["covariance"].as_array().unwrap().len(), n);
    for id in ["cam1", "cam2", "cam3", "cam4"] {
        assert!(out_dir.join(format!("{id}.json")).is_file(), "{id}");
    }
    // A second run refuses to replace them.
    let before = std::fs::read(out_dir.join("rig-adjustment.json")).unwrap();
    let again = calibrate();
    assert!(!again.status.success() && String::from_utf8_lossy(&again.stderr).contains("--force"));
    assert_eq!(
        std::fs::read(out_dir.join("rig-adjustment.json")).unwrap(),
        before
    );
}

#[test]
fn uncertainty_predicts_a_designs_gyro_budget_both_ways() {
    let out = gyrocal()
        .arg("uncertainty")
        .args(["--gyro", "tactical", "--survey-mm", "0.3", "--seconds", "6"])
        .arg("--json")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for cal in ["per_camera", "self_calibrated"] {
        let sf = &v[cal]["scale factor (ppm)"];
        let (stat, reference, total) = (
            sf["statistical"].as_f64().unwrap(),
            sf["reference"].as_f64().unwrap(),
            sf["total"].as_f64().unwrap(),
        );
        // The total is the statistical and the reference's shares together.
        assert!(
            stat > 0.0 && reference > 0.0 && total > stat && total > reference,
            "{cal}: {sf}"
        );
        assert!(
            sf["sources"]["marker survey"].as_f64().unwrap() > 0.0,
            "{cal}: {sf}"
        );
    }
    assert!(v["self_calibrated"]["scale factor (ppm)"]["sources"]["spot frames"].is_number());
    assert!(v["per_camera"]["scale factor (ppm)"]["sources"]["spot frames"].is_null());
    // The paper's rig states no survey: the prediction needs one.
    let out = gyrocal()
        .arg("uncertainty")
        .args(["--gyro", "tactical"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--survey-mm"), "{err}");
}
