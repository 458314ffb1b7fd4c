//! The viewer on a small simulated run (tests/common): every view shows what the files hold,
//! the timeline drives them, and bad input is reported, all headless (egui_kittest without a
//! renderer; the views are checked through what they report having drawn and through the
//! AccessKit tree).

mod common;

use egui::Key;
use egui_kittest::Harness;
use egui_kittest::kittest::Queryable as _;
use gyrocal_viewer::{Tab, ViewerApp};
use std::time::{Duration, Instant};

fn harness(app: ViewerApp) -> Harness<'static, ViewerApp> {
    Harness::builder()
        .with_size(egui::vec2(1400.0, 860.0))
        .build_ui_state(|ui, app: &mut ViewerApp| app.show(ui), app)
}

/// Steps until the app has nothing left to load or decode (and a few frames more, so that
/// what arrived is drawn).
fn settle(h: &mut Harness<'static, ViewerApp>) {
    let start = Instant::now();
    let mut idle_frames = 0;
    while idle_frames < 3 {
        h.step();
        if h.state().is_idle() {
            idle_frames += 1;
        } else {
            idle_frames = 0;
            std::thread::sleep(Duration::from_millis(5));
        }
        assert!(
            start.elapsed() < Duration::from_secs(300),
            "the viewer did not finish loading: {:?}",
            h.state().problems()
        );
    }
}

fn open_fixture() -> Harness<'static, ViewerApp> {
    let file = common::fixture().join("demo.attitude.mcap");
    let mut h = harness(ViewerApp::new(Some(file)));
    settle(&mut h);
    h
}

#[test]
fn the_attitude_result_opens_with_its_companions_and_every_view() {
    let h = open_fixture();
    let app = h.state();
    assert_eq!(app.load_error(), None);
    let o = app.opened().expect("opened");
    let names = |p: &Option<std::path::PathBuf>| {
        p.as_ref()
            .and_then(|p| p.file_name())
            .map(|n| n.to_string_lossy().into_owned())
    };
    assert_eq!(names(&o.sources.recording).as_deref(), Some("demo.mcap"));
    assert_eq!(names(&o.sources.rig).as_deref(), Some("demo.rig.toml"));
    h.get_by_label_contains("recording: demo.mcap");
    let scene = o.scene.as_ref().expect("the rig");
    assert_eq!(scene.cameras.len(), 4);
    assert!(
        scene.cameras.iter().all(|c| c.calibration.is_some()),
        "calibrated cameras"
    );

    let s = app.summary();
    assert_eq!(s.view3d.screens, 2);
    assert_eq!(s.view3d.cameras, 4);
    assert_eq!(
        s.view3d.measured_spots,
        4,
        "the first frame's spots: {:?}",
        app.spots()
    );
    assert_eq!(s.view3d.predicted_spots, 4, "the pose's spots");
    assert!(s.pose.is_some());
    // The image view: cam1's frame with its blobs and the reprojected spots.
    assert!(s.image.image, "an image is shown");
    assert!(s.image.centroids >= 1, "{:?}", s.image);
    assert_eq!(s.image.centroids, s.image.reprojections, "{:?}", s.image);
    h.get_by_label_contains("/cam1/image");
    // The attitude plots, with data.
    assert_eq!(s.plots.plots, 3);
    assert!(s.plots.points > 100, "{:?}", s.plots);
    h.get_by_label_contains("frame at 0.000 s: yaw");
    // The gyro and its fit loaded.
    let g = app.gyro().expect("gyro series");
    assert!(g.raw.len() > 300, "{} gyro samples", g.raw.len());
    assert!(g.reference.as_ref().is_some_and(|r| r.len() > 60));
    let f = app
        .fit()
        .unwrap_or_else(|| panic!("no gyro fit: {:?}", app.problems()));
    assert!(f.allan().is_some(), "Allan deviation");
    assert!(f.residuals.len() > 60);
}

#[test]
fn the_timeline_steps_frames_and_the_views_follow() {
    let mut h = open_fixture();
    let times: Vec<f64> = h
        .state()
        .attitude()
        .expect("attitude")
        .series
        .times()
        .to_vec();
    let first_spots = h.state().spots().expect("spots").t_ns;
    let first_pose = h.state().summary().pose.expect("pose");
    assert_eq!(first_pose.t, times[0]);

    h.key_press(Key::ArrowRight);
    settle(&mut h);
    assert_eq!(h.state().timeline.t, times[1]);
    let p = h.state().summary().pose.expect("pose");
    assert_eq!(p.t, times[1]);
    assert_ne!(p.angles, first_pose.angles, "the model moved");
    let spots = h.state().spots().expect("spots");
    let step_ns = ((times[1] - times[0]) * 1e9).round() as i128;
    assert!(
        (spots.t_ns - first_spots - step_ns).abs() < 1000,
        "spots follow the frame"
    );

    // End, then Home, then a second forward with shift.
    h.key_press(Key::End);
    settle(&mut h);
    let end = h.state().timeline.span.1;
    assert_eq!(h.state().timeline.t, end);
    h.get_by_label(&format!("t = {end:.3} s"));
    h.key_press(Key::Home);
    settle(&mut h);
    assert_eq!(h.state().timeline.t, h.state().timeline.span.0);

    // Playing moves time forward by itself.
    h.key_press(Key::Space);
    h.step();
    assert!(h.state().timeline.playing);
    std::thread::sleep(Duration::from_millis(60));
    h.step();
    h.step();
    assert!(h.state().timeline.t > h.state().timeline.span.0);
    h.key_press(Key::Space);
    h.step();
    assert!(!h.state().timeline.playing);

    // A frame in the middle: the 3D trail has grown behind the model.
    let mid = times[times.len() / 2];
    h.state_mut().timeline.set(mid);
    settle(&mut h);
    let s = h.state().summary();
    assert_eq!(s.pose.expect("pose").t, mid);
    assert!(s.view3d.trail > 10, "{:?}", s.view3d);
}

#[test]
fn each_tab_shows_its_plot() {
    let mut h = open_fixture();
    for (tab, plots) in [(Tab::Gyro, 3), (Tab::Residuals, 1), (Tab::Allan, 1)] {
        h.state_mut().tab = tab;
        settle(&mut h);
        let s = h.state().summary();
        assert_eq!(s.plots.plots, plots, "{tab:?}");
        assert!(s.plots.points > 10, "{tab:?}: {:?}", s.plots);
    }
    h.state_mut().tab = Tab::Residuals;
    settle(&mut h);
    h.get_by_label_contains("residual RMS");
    h.state_mut().tab = Tab::Allan;
    settle(&mut h);
    assert_eq!(
        h.query_all_by_label_contains("ARW").count(),
        3,
        "one noise line per axis"
    );
    h.state_mut().tab = Tab::Calibration;
    settle(&mut h);
    let c = h.state().summary().calibration;
    // Every marker of the first camera with its residual vector, and its statistics.
    assert!(c.vectors > 10, "{c:?}");
    h.get_by_label("RMS");
}

#[test]
fn another_camera_shows_its_own_image() {
    let mut h = open_fixture();
    h.state_mut().image.camera = 2;
    settle(&mut h);
    h.get_by_label_contains("/cam3/image");
    let s = h.state().summary();
    assert!(s.image.image);
    assert_eq!(s.image.centroids, s.image.reprojections);
}

#[test]
fn the_recording_opens_with_its_attitude_result() {
    let file = common::fixture().join("demo.mcap");
    let mut h = harness(ViewerApp::new(Some(file)));
    settle(&mut h);
    let o = h.state().opened().expect("opened");
    let att = o
        .sources
        .attitude
        .as_ref()
        .and_then(|p| p.file_name())
        .map(|n| n.to_string_lossy().into_owned());
    assert_eq!(att.as_deref(), Some("demo.attitude.mcap"));
    assert!(h.state().attitude().is_some());
}

#[test]
fn a_bare_recording_is_measured_in_the_background_and_nothing_is_written_beside_it() {
    // The fixture's recording with its rig and cameras, but no attitude result.
    let dir = tempfile::tempdir().unwrap();
    for name in [
        "demo.mcap",
        "demo.rig.toml",
        "cam1.json",
        "cam2.json",
        "cam3.json",
        "cam4.json",
    ] {
        std::fs::copy(common::fixture().join(name), dir.path().join(name)).unwrap();
    }
    let before: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
    let mut h = harness(ViewerApp::new(Some(dir.path().join("demo.mcap"))));
    // While it measures, the frames posed so far show (the track grows, never shrinks).
    let start = Instant::now();
    let mut seen = Vec::new();
    while !h.state().is_idle() {
        h.step();
        if let Some(a) = h.state().attitude()
            && seen.last() != Some(&a.series.len())
        {
            seen.push(a.series.len());
        }
        std::thread::sleep(Duration::from_millis(5));
        assert!(
            start.elapsed() < Duration::from_secs(300),
            "{:?}",
            h.state().problems()
        );
    }
    settle(&mut h);
    let app = h.state();
    assert_eq!(app.load_error(), None);
    assert!(app.problems().is_empty(), "{:?}", app.problems());
    let measured = app.attitude().expect("the attitude, measured").series.len();
    // As many posed frames as the result `gyrocal attitude` wrote for the same recording.
    let reference = open_fixture();
    let written = reference.state().attitude().unwrap().series.len();
    assert_eq!(measured, written);
    assert!(seen.windows(2).all(|w| w[0] < w[1]), "{seen:?}");
    // Its result is a temporary file, not one beside the user's recording.
    let o = app.opened().unwrap();
    let att = o.sources.attitude.as_ref().expect("the measured result");
    assert!(!att.starts_with(dir.path()));
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), before.len());
    // The measured result drives the spots of a frame as a written one does.
    assert!(app.gyro().is_some() && app.fit().is_some());
}

#[test]
fn a_file_that_is_not_mcap_is_reported_by_name() {
    let dir = std::env::temp_dir().join(format!("gyrocal-viewer-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join("notes.mcap");
    std::fs::write(&bad, b"this is not an MCAP file").unwrap();
    let mut h = harness(ViewerApp::new(Some(bad.clone())));
    settle(&mut h);
    let e = h.state().load_error().expect("an error").to_owned();
    assert!(e.contains("notes.mcap"), "{e}");
    h.get_by_label_contains("Error:");
    drop(h);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_runs_gyro_report_shows_its_budget_by_source() {
    use gyrocal_io::run::{RunOptions, run};
    // `gyrocal run` on the fixture's recording: its directory holds attitude.mcap beside
    // gyro.json, whose report carries the budget.
    let fixture = common::fixture();
    let dir = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("viewer-run");
    let _ = std::fs::remove_dir_all(&dir);
    let rig_path = fixture.join("demo.rig.toml");
    let rig = gyrocal_io::files::rig::Rig::read(&rig_path).unwrap();
    let options = RunOptions {
        output_dir: dir.clone(),
        self_calibration: true,
        // With the scale factors' asymmetry, a further term the table shows when estimated.
        fit: gyrocal_core::gyro::GyroFitOptions {
            terms: gyrocal_core::gyro::Terms {
                asymmetry: true,
                ..gyrocal_core::gyro::Terms::STATIC
            },
            ..gyrocal_core::gyro::GyroFitOptions::default()
        },
        gyro_range: None,
        force: true,
        live: None,
    };
    let r = run(&rig, &fixture.join("demo.mcap"), &options, &mut ()).unwrap();
    let budget = r.result.report.budget.as_ref().expect("a budget");
    // Its certificate against a specification that limits the scale factors only.
    let spec = dir.join("spec.toml");
    std::fs::write(
        &spec,
        "name = \"sheet\"\n[limits]\nscale_factor_error_ppm = { max_abs = 1e9 }\n\
         scale_factor_asymmetry_ppm = { max_abs = 1e9 }\n",
    )
    .unwrap();
    let cert = gyrocal_certificate::gather(&gyrocal_certificate::Inputs {
        results_dir: dir.clone(),
        spec: Some(spec),
        ..gyrocal_certificate::Inputs::default()
    })
    .unwrap();
    cert.write_html(&dir.join("certificate.html"), true)
        .unwrap();
    let inputs = gyrocal_viewer::data::Inputs {
        file: r.files.attitude_mcap.clone(),
        rig: Some(rig_path),
        recording: Some(fixture.join("demo.mcap")),
        attitude: None,
    };
    let mut h = harness(ViewerApp::with_inputs(Some(inputs)));
    settle(&mut h);
    assert!(h.state().report().is_some(), "{:?}", h.state().problems());
    h.state_mut().tab = Tab::Residuals;
    settle(&mut h);
    let drawn = h.state().summary().budget;
    // Scale factors, misalignments, biases and the clock offset, as the command line's table,
    // and the asymmetries.
    assert_eq!(drawn.rows, 16, "{drawn:?}");
    assert_eq!(drawn.sources, budget.sources.len());
    assert_eq!(drawn.exact, budget.exact.len());
    // The certificate's verdict and each limited coefficient's, beside the budget.
    assert_eq!(drawn.judged, 6, "{drawn:?}");
    h.get_by_label("certificate: PASS (against sheet)");
    h.get_by_label("U (k = 2)");
    assert_eq!(h.query_all_by_label("PASS").count(), 6);
    h.get_by_label("scale-factor asymmetry, x (ppm)");
    h.get_by_label_contains("uncertainty budget (gyro.json)");
    for column in ["statistical", "spot frames", "reference", "total"] {
        h.get_by_label(column);
    }
    h.get_by_label("scale factor x (ppm)");
    // The total of the first scale factor as the report gives it.
    let total = r.result.report.scale_factor_error_ppm[0].std_total.unwrap();
    assert!(
        h.query_all_by_label(&format!("{total:.2}")).count() >= 1,
        "total {total:.2} not shown"
    );
    assert_eq!(
        h.query_all_by_label_contains("taken as exact:").count(),
        budget.exact.len()
    );
    // The residuals' plot is still drawn below it.
    assert_eq!(h.state().summary().plots.plots, 1);
}
