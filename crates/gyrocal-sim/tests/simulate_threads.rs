//! The simulation does not depend on the number of threads rendering it: every image has its own
//! noise stream and the images are written in camera order.

use gyrocal_io::files::rig::Rig;
use gyrocal_sim::{GyroGrade, GyroOptions, SimOptions, simulate};
use std::path::Path;

/// The recording and the truth file of `options` simulated on a pool of `threads` threads, in a
/// folder of their own (the truth names its recording).
fn simulate_on(threads: usize, rig: &Rig, options: &SimOptions, dir: &Path) -> (Vec<u8>, Vec<u8>) {
    let dir = dir.join(format!("{threads}-threads"));
    std::fs::create_dir(&dir).unwrap();
    let rec = dir.join("sim.mcap");
    let truth = dir.join("sim.truth.json");
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap()
        .install(|| simulate(rig, options, &rec, &truth, false, &mut |_| ()))
        .unwrap();
    (std::fs::read(rec).unwrap(), std::fs::read(truth).unwrap())
}

#[test]
fn recording_is_the_same_on_one_thread_and_on_three() {
    let dir = tempfile::tempdir().unwrap();
    // Four binned cameras, the calibration sequence, spot frames and a noisy gyro.
    let rig = Rig::paper_binned(8);
    let options = SimOptions {
        seed: 23,
        duration_s: 0.2,
        rate_hz: 40.0,
        gyro: Some(GyroOptions::preset(GyroGrade::Consumer)),
        ..SimOptions::default()
    };
    let (rec1, truth1) = simulate_on(1, &rig, &options, dir.path());
    let (rec3, truth3) = simulate_on(3, &rig, &options, dir.path());
    assert!(rec1 == rec3, "the recordings differ");
    assert!(truth1 == truth3, "the truth files differ");
}
