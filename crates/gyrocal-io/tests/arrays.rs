//! A simulation written as files (`simulation_files`) and read back as columns (`arrays`): the
//! frames computed from the images against the truth, the gyro's samples, an attitude result
//! written by the pipeline's writer read back to the same numbers, and the requests refused.

use gyrocal_io::arrays::{ArrayRequest, ArraysError, SourceKind, read_arrays};
use gyrocal_io::files::rig::Rig;
use gyrocal_io::pipeline::output::AttitudeWriter;
use gyrocal_io::pipeline::{PipelineOptions, process_recording};
use gyrocal_output::write::WriteError;
use gyrocal_sim::files::{SimulationFiles, simulate_to_files};
use gyrocal_sim::{GyroGrade, GyroOptions, SimError, SimOptions, Truth};
use std::path::Path;

fn options() -> SimOptions {
    SimOptions {
        duration_s: 0.2,
        rate_hz: 50.0,
        frames_per_marker: 0,
        gyro: Some(GyroOptions::preset_drawn(GyroGrade::Tactical, 1)),
        ..SimOptions::default()
    }
}

fn simulated(dir: &Path) -> (SimulationFiles, Truth) {
    let rig = Rig::paper_binned(4);
    let files = SimulationFiles::new(&rig, &dir.join("sim.mcap"), None);
    let truth = simulate_to_files(&rig, &options(), &files, false, &mut |_| {}).unwrap();
    (files, truth)
}

#[test]
fn simulation_files_are_a_rig_that_reads_back() {
    let dir = tempfile::tempdir().unwrap();
    let (files, truth) = simulated(dir.path());
    assert_eq!(files.rig, dir.path().join("sim.rig.toml"));
    assert_eq!(files.truth, dir.path().join("sim.truth.json"));
    assert_eq!(files.cameras[0], dir.path().join("sim.cam1.json"));
    for p in files.all() {
        assert!(p.is_file(), "{}", p.display());
    }
    let rig = Rig::read(&files.rig).unwrap();
    for (c, t) in rig.cameras.iter().zip(&truth.cameras) {
        assert_eq!(c.model, Some(t.camera.camera), "camera {}", c.id);
    }
    assert_eq!(rig.topics.gyro, truth.gyro.as_ref().unwrap().topic);
}

#[test]
fn existing_files_are_refused_before_simulating() {
    let dir = tempfile::tempdir().unwrap();
    let rig = Rig::paper_binned(8);
    let files = SimulationFiles::new(&rig, &dir.path().join("a.mcap"), None);
    std::fs::write(&files.cameras[2], "keep me").unwrap();
    let o = SimOptions {
        gyro: None,
        ..options()
    };
    let err = simulate_to_files(&rig, &o, &files, false, &mut |_| {}).unwrap_err();
    assert!(
        matches!(&err, SimError::Write(WriteError::Exists { path }) if *path == files.cameras[2]),
        "{err}"
    );
    assert!(!files.recording.exists() && !files.truth.exists());
    assert_eq!(
        std::fs::read_to_string(&files.cameras[2]).unwrap(),
        "keep me"
    );
    simulate_to_files(&rig, &o, &files, true, &mut |_| {}).unwrap();
    assert!(
        std::fs::read_to_string(&files.cameras[2])
            .unwrap()
            .contains("tsai")
    );
}

#[test]
fn recording_and_attitude_result_read_as_the_same_columns() {
    let dir = tempfile::tempdir().unwrap();
    let (files, truth) = simulated(dir.path());
    let rig = Rig::read(&files.rig).unwrap();
    let request = ArrayRequest {
        rig: Some(&rig),
        ..ArrayRequest::default()
    };
    let a = read_arrays(&files.recording, &request, &mut |_| {}).unwrap();
    assert_eq!(a.kind, SourceKind::Recording);
    let f = &a.frames;
    assert_eq!(f.len(), truth.frames.len(), "skipped: {:?}", a.skipped);
    assert_eq!(a.epoch_ns, f.stamp_ns[0]);
    assert_eq!(a.summary.unwrap().posed, f.len() as u64);
    for (i, t) in truth.frames.iter().enumerate() {
        assert_eq!(f.stamp_ns[i], t.stamp_ns as i64);
        assert!((f.t_s[i] - (f.stamp_ns[i] - a.epoch_ns) as f64 * 1e-9).abs() < 1e-15);
        for k in 0..3 {
            let err = f.euler_rad[i][k] - t.angles_rad[k];
            let std = f.euler_cov_rad2[i][k][k].sqrt();
            assert!(err.abs() < 6.0 * std, "frame {i} angle {k}: {err} vs {std}");
        }
    }
    // The gyro: every sample the simulation wrote.
    let g = a.gyro.as_ref().unwrap();
    let samples: Vec<_> = truth.gyro_samples().unwrap().collect();
    assert_eq!(g.stamp_ns.len(), samples.len());
    for (s, (&stamp, raw)) in samples.iter().zip(g.stamp_ns.iter().zip(&g.raw)) {
        assert_eq!(stamp, s.stamp_ns as i64);
        assert_eq!(*raw, s.raw);
    }
    assert_eq!(g.stats.samples, samples.len());
    assert!((g.stats.median_interval_s - 0.0025).abs() < 1e-9);

    // The same frames through the attitude writer, read back.
    let cams: Vec<_> = rig.cameras.iter().map(|c| c.model.unwrap()).collect();
    let out = dir.path().join("att.mcap");
    let mut w =
        AttitudeWriter::create(&out, &dir.path().join("att.csv"), &rig, &cams, false).unwrap();
    process_recording(
        &rig,
        &cams,
        &files.recording,
        &PipelineOptions::for_rig(&rig),
        &mut |r| w.write(r).map_err(|e| e.to_string()),
        &mut |_| {},
    )
    .unwrap();
    w.finish().unwrap();
    let b = read_arrays(&out, &ArrayRequest::default(), &mut |_| {}).unwrap();
    assert_eq!(b.kind, SourceKind::AttitudeResult);
    assert!(b.gyro.is_none() && b.summary.is_none());
    assert_eq!(b.epoch_ns, a.epoch_ns);
    let r = &b.frames;
    assert_eq!(r.stamp_ns, f.stamp_ns);
    assert_eq!(r.t_s, f.t_s);
    assert_eq!(r.spots_mm, f.spots_mm);
    assert_eq!(r.spot_cov_mm2, f.spot_cov_mm2);
    assert_eq!(r.chi2, f.chi2);
    for i in 0..f.len() {
        for k in 0..3 {
            assert!((r.euler_rad[i][k] - f.euler_rad[i][k]).abs() < 1e-12);
            assert!((r.position_mm[i][k] - f.position_mm[i][k]).abs() < 1e-9);
            for j in 0..3 {
                let (x, y) = (r.euler_cov_rad2[i][k][j], f.euler_cov_rad2[i][k][j]);
                assert!((x - y).abs() <= 1e-6 * y.abs().max(1e-18), "{x} vs {y}");
                let (x, y) = (
                    r.rotation_cov_body_rad2[i][k][j],
                    f.rotation_cov_body_rad2[i][k][j],
                );
                assert!((x - y).abs() <= 1e-9 * y.abs().max(1e-18), "{x} vs {y}");
            }
        }
    }
}

#[test]
fn topics_and_windows() {
    let dir = tempfile::tempdir().unwrap();
    let (files, truth) = simulated(dir.path());
    let rig = Rig::read(&files.rig).unwrap();
    let gyro_topic = [rig.topics.gyro.clone()];
    let only_gyro = ArrayRequest {
        rig: Some(&rig),
        topics: Some(&gyro_topic),
        ..ArrayRequest::default()
    };
    let a = read_arrays(&files.recording, &only_gyro, &mut |_| {}).unwrap();
    assert!(a.frames.is_empty() && a.summary.is_none());
    let g = a.gyro.unwrap();
    assert_eq!(a.epoch_ns, g.stamp_ns[0]);
    assert_eq!(g.t_s[0], 0.0);
    // Without a rig: the one IMU topic.
    let no_rig = read_arrays(&files.recording, &ArrayRequest::default(), &mut |_| {}).unwrap();
    assert_eq!(no_rig.gyro.unwrap().stamp_ns, g.stamp_ns);
    // A log-time window, inclusive.
    let (s, e) = (truth.frames[2].stamp_ns, truth.frames[5].stamp_ns);
    let window = ArrayRequest {
        rig: Some(&rig),
        start_ns: Some(s),
        end_ns: Some(e),
        epoch_ns: Some(0),
        ..ArrayRequest::default()
    };
    let w = read_arrays(&files.recording, &window, &mut |_| {}).unwrap();
    assert_eq!(
        w.frames.stamp_ns,
        [2, 3, 4, 5].map(|i| truth.frames[i].stamp_ns as i64)
    );
    assert_eq!(w.frames.t_s[0], s as f64 * 1e-9);
    let wg = w.gyro.unwrap();
    assert!(wg.stamp_ns.iter().all(|&t| t >= s as i64 && t <= e as i64));
    // 60 ms at 400 Hz: 24 intervals, so 24 or 25 samples as the two clocks' phases fall.
    assert!(
        (24..=25).contains(&wg.stamp_ns.len()),
        "{}",
        wg.stamp_ns.len()
    );
}

#[test]
fn requests_that_do_not_fit_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let (files, _) = simulated(dir.path());
    let rig = Rig::read(&files.rig).unwrap();
    let message =
        |request: &ArrayRequest<'_>| match read_arrays(&files.recording, request, &mut |_| {}) {
            Err(ArraysError::Request(m)) => m,
            other => panic!("expected a refused request, got {other:?}"),
        };
    let nope = ["/nope".to_owned()];
    let m = message(&ArrayRequest {
        topics: Some(&nope),
        ..ArrayRequest::default()
    });
    assert!(m.contains("no topic /nope") && m.contains("/imu"), "{m}");
    let one_camera = [rig.cameras[0].topic.clone()];
    let m = message(&ArrayRequest {
        rig: Some(&rig),
        topics: Some(&one_camera),
        ..ArrayRequest::default()
    });
    assert!(m.contains("needs the images of every camera"), "{m}");
    let m = message(&ArrayRequest {
        start_ns: Some(10),
        end_ns: Some(9),
        ..ArrayRequest::default()
    });
    assert_eq!(m, "start (10 ns) is after end (9 ns)");
    let mut uncalibrated = rig.clone();
    uncalibrated.cameras[1].model = None;
    let m = message(&ArrayRequest {
        rig: Some(&uncalibrated),
        ..ArrayRequest::default()
    });
    assert!(
        m.contains("camera cam2 of the rig has no calibration file"),
        "{m}"
    );
}
