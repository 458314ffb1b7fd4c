//! `gyrocal_io::run::run`, the whole chain behind `gyrocal run` and `gyrocal.run`, on a short
//! simulated recording: the files it writes, the budget it makes, and the two files that read
//! back exactly (the gyro report, the self-calibration's reference).

use gyrocal_core::gyro::{GyroFitOptions, GyroModel, Terms};
use gyrocal_io::files::rig::Rig;
use gyrocal_io::gyro::file::read_gyro_file;
use gyrocal_io::run::{RunError, RunOptions, Stage, run};
use gyrocal_io::self_calibration::read_adjustment_reference;
use gyrocal_sim::{GyroGrade, GyroOptions, SimOptions, simulate};
use std::path::Path;

/// The demo's rig at 2 x 2 binning, simulated for 1 s at 100 Hz with a tactical gyro.
fn simulated(dir: &Path) -> Rig {
    let options = SimOptions {
        duration_s: 1.0,
        rate_hz: 100.0,
        gyro: Some(GyroOptions::preset(GyroGrade::Tactical)),
        ..SimOptions::default()
    };
    let mut rig = Rig::paper_binned(2);
    for c in &mut rig.cameras {
        c.gain_e_per_dn = Some(options.sensor_model().gain_e_per_dn);
    }
    simulate(
        &rig,
        &options,
        &dir.join("sim.mcap"),
        &dir.join("sim.truth.json"),
        false,
        &mut |_| {},
    )
    .unwrap();
    // The run calibrates the cameras itself.
    for c in &mut rig.cameras {
        c.model = None;
    }
    rig
}

fn options(dir: &Path, self_calibration: bool) -> RunOptions {
    RunOptions {
        output_dir: dir.to_owned(),
        self_calibration,
        // The simulator's clocks are near: a bounded search, as the demo's tests do.
        fit: GyroFitOptions {
            terms: Terms {
                g_sensitivity: false,
                ..Terms::STATIC
            },
            max_time_offset_s: Some(0.5),
            initial: GyroModel::IDEAL,
            ..GyroFitOptions::default()
        },
        gyro_range: None,
        force: false,
        live: None,
    }
}

/// Records the stages in order.
#[derive(Default)]
struct Stages(Vec<Stage>, usize);

impl gyrocal_io::run::RunHook for Stages {
    fn stage(&mut self, stage: Stage) {
        self.0.push(stage);
    }
    fn cameras(&mut self, _done: gyrocal_io::run::CamerasDone<'_>) {
        self.1 += 1;
    }
    fn stop_requested(&self) -> bool {
        false
    }
}

#[test]
fn a_self_calibrated_run_writes_its_files_and_a_budget_that_reads_back() {
    let dir = tempfile::tempdir().unwrap();
    let rig = simulated(dir.path());
    let out = dir.path().join("run");
    let mut stages = Stages::default();
    let r = run(
        &rig,
        &dir.path().join("sim.mcap"),
        &options(&out, true),
        &mut stages,
    )
    .unwrap();
    assert_eq!(
        stages.0,
        [
            Stage::Cameras,
            Stage::SelfCalibration,
            Stage::Attitude,
            Stage::Gyro,
            Stage::Budget
        ]
    );
    assert_eq!(stages.1, 1, "the cameras are reported once");
    for p in r.files.cameras.iter().chain([
        r.files.adjustment.as_ref().unwrap(),
        &r.files.attitude_mcap,
        &r.files.attitude_csv,
        &r.files.gyro,
    ]) {
        assert!(p.is_file(), "{}", p.display());
    }
    assert!(r.pipeline.posed > 50, "{:?}", r.pipeline);
    let budget = r.result.budget.as_ref().expect("a budget");
    let names: Vec<&str> = budget.sources.iter().map(|s| s.name.as_str()).collect();
    assert!(names.contains(&"spot frames"), "{names:?}");
    for (k, (t, s)) in budget
        .std_total
        .iter()
        .zip(&budget.std_statistical)
        .enumerate()
    {
        assert!(t >= s, "parameter {k}: total {t} < statistical {s}");
    }
    // gyro.json reads back to the same fit and budget, bit for bit.
    let file = read_gyro_file(&r.files.gyro).unwrap();
    assert_eq!(file.fit, r.result.fit);
    let b = file.budget.expect("budget_std");
    assert_eq!(b.std_total, budget.std_total.to_vec());
    assert_eq!(b.std_reference, budget.std_reference.to_vec());
    assert_eq!(b.exact, budget.exact);
    assert_eq!(
        file.report.budget.as_ref().map(|s| &s.sources),
        r.result.report.budget.as_ref().map(|s| &s.sources)
    );
    // rig-adjustment.json gives back the reference the budget was made of.
    let reference = read_adjustment_reference(r.files.adjustment.as_ref().unwrap(), &rig).unwrap();
    assert_eq!(reference, r.reference);

    // Again without force: refused before any work, nothing replaced.
    let before = std::fs::read(&r.files.gyro).unwrap();
    let again = run(
        &rig,
        &dir.path().join("sim.mcap"),
        &options(&out, true),
        &mut (),
    );
    match again {
        Err(RunError::Write(gyrocal_output::write::WriteError::Exists { path })) => {
            assert_eq!(path, r.files.gyro)
        }
        other => panic!("{:?}", other.map(|r| r.files)),
    }
    assert_eq!(std::fs::read(&r.files.gyro).unwrap(), before);
}

#[test]
fn a_per_camera_run_and_bad_inputs() {
    let dir = tempfile::tempdir().unwrap();
    let rig = simulated(dir.path());
    let out = dir.path().join("own");
    let r = run(
        &rig,
        &dir.path().join("sim.mcap"),
        &options(&out, false),
        &mut (),
    )
    .unwrap();
    assert!(r.self_calibration.is_none() && r.files.adjustment.is_none());
    assert!(!out.join("rig-adjustment.json").exists());
    let names: Vec<&str> = r
        .result
        .budget
        .as_ref()
        .unwrap()
        .sources
        .iter()
        .map(|s| s.name.as_str())
        .collect();
    assert!(names.contains(&"camera calibration") && !names.contains(&"spot frames"));
    // A stop requested as the attitude begins (the hook is polled between stages; the
    // pipeline polls the process's request itself): the run ends before the gyro, the
    // cameras written are complete and there is no report.
    struct StopAt(Stage, bool);
    impl gyrocal_io::run::RunHook for StopAt {
        fn stage(&mut self, stage: Stage) {
            self.1 |= stage == self.0;
        }
        fn stop_requested(&self) -> bool {
            self.1
        }
    }
    let stopped = dir.path().join("stopped");
    let e = run(
        &rig,
        &dir.path().join("sim.mcap"),
        &options(&stopped, false),
        &mut StopAt(Stage::Attitude, false),
    )
    .unwrap_err();
    assert!(matches!(e, RunError::Interrupted(_)), "{e}");
    assert!(stopped.join("cam1.json").is_file());
    assert!(!stopped.join("gyro.json").exists());
    // A recording that is not there: the step and the file are named.
    let missing = dir.path().join("missing.mcap");
    let e = run(
        &rig,
        &missing,
        &options(&dir.path().join("x"), true),
        &mut (),
    )
    .unwrap_err();
    let text = e.to_string();
    assert!(
        text.contains("marker sequence") && text.contains("missing.mcap"),
        "{text}"
    );
    // A gyro report that is not one.
    let bad = dir.path().join("bad.json");
    std::fs::write(&bad, "{\"report\": 1}").unwrap();
    let e = read_gyro_file(&bad).unwrap_err().to_string();
    assert!(
        e.contains("bad.json") && e.contains("not a gyro report"),
        "{e}"
    );
}
