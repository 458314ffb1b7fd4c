//! A small simulated run for the UI tests, made once per test binary: the simulator's recording
//! of a binned paper rig (calibration markers, 6 s of the moving model at 16 Hz, enough intervals
//! for the gyro fit's Allan deviation, a tactical
//! gyro), the cameras calibrated from it, and the attitude computed from its images, all with
//! gyrocal's own code and laid out as `gyrocal demo --keep` lays them out.

use gyrocal_io::files::rig::Rig;
use gyrocal_io::pipeline::markers::calibrate_cameras;
use gyrocal_io::pipeline::output::AttitudeWriter;
use gyrocal_io::pipeline::{PipelineOptions, process_recording};
use gyrocal_output::write_atomic;
use gyrocal_sim::{GyroGrade, GyroOptions, SimOptions, simulate};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// The directory with `demo.mcap`, `demo.attitude.mcap`, `demo.rig.toml` and `<camera>.json`.
pub fn fixture() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    // Cargo's scratch directory for integration tests: remade by every run of this binary.
    DIR.get_or_init(|| make(&Path::new(env!("CARGO_TARGET_TMPDIR")).join("viewer-fixture")))
}

/// Frames per second of the fixture.
pub const RATE_HZ: f64 = 16.0;

fn make(dir: &Path) -> PathBuf {
    let _ = std::fs::remove_dir_all(dir);
    std::fs::create_dir_all(dir).expect("creating the fixture directory");
    let options = SimOptions {
        seed: 1,
        duration_s: 6.0,
        rate_hz: RATE_HZ,
        gyro: Some(GyroOptions::preset(GyroGrade::Tactical)),
        // Spots and markers twice the default size: on the 4x4-binned cameras (small images,
        // a quick test) they then cover as many pixels as in the 2x2-binned demo.
        spot_sigma_mm: 30.0,
        marker_sigma_mm: 20.0,
        ..SimOptions::default()
    };
    let mut rig = Rig::paper_binned(4);
    for c in &mut rig.cameras {
        c.gain_e_per_dn = Some(options.sensor_model().gain_e_per_dn);
    }
    let recording = dir.join("demo.mcap");
    simulate(
        &rig,
        &options,
        &recording,
        &dir.join("demo.truth.json"),
        true,
        &mut |_| {},
    )
    .expect("simulating the fixture");
    let mut rig_file = rig.clone();
    for c in &mut rig_file.cameras {
        c.model = None;
    }
    write_atomic(
        &dir.join("demo.rig.toml"),
        rig_file.to_toml().as_bytes(),
        true,
    )
    .expect("rig");
    let mut cameras = Vec::new();
    for (rc, c) in rig
        .cameras
        .iter()
        .zip(calibrate_cameras(&rig, &recording).expect("markers"))
    {
        let file = c.result.expect("calibrating a fixture camera");
        write_atomic(
            &dir.join(format!("{}.json", rc.id)),
            file.to_json().as_bytes(),
            true,
        )
        .expect("camera file");
        cameras.push(file.camera);
    }
    let mut writer = AttitudeWriter::create(
        &dir.join("demo.attitude.mcap"),
        &dir.join("demo.attitude.csv"),
        &rig,
        &cameras,
        true,
    )
    .expect("attitude writer");
    let (mut frames, mut posed) = (0usize, 0usize);
    process_recording(
        &rig,
        &cameras,
        &recording,
        &PipelineOptions::for_rig(&rig),
        &mut |r| {
            frames += 1;
            posed += usize::from(r.result.is_ok());
            writer.write(r).map_err(|e| e.to_string())
        },
        &mut |_| {},
    )
    .expect("attitude of the fixture");
    writer.finish().expect("finishing the attitude output");
    assert!(
        posed * 4 >= frames * 3,
        "only {posed} of {frames} fixture frames have a pose"
    );
    dir.to_owned()
}
