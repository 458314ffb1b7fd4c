//! The pipeline's frames are processed on the rayon pool: every frame record (pose,
//! covariances, spots, reasons) is the same whatever the pool's thread count, and whether the
//! pool is the caller's or one of the options' own.

use gyrocal_core::camera::Camera;
use gyrocal_io::files::rig::Rig;
use gyrocal_io::pipeline::{FrameError, FrameRecord, PipelineOptions, process_recording};
use gyrocal_mcap::{Decoded, MessageFilter, Recording, RecordingWriter, WriterOptions, decode};
use gyrocal_sim::{SimOptions, simulate};
use std::path::Path;

/// A short simulated recording of the binned paper rig, with frame 3's image of cam2 left out
/// so that one frame has a reason instead of a pose.
fn recording(dir: &Path) -> (Rig, Vec<Camera>, std::path::PathBuf, usize) {
    let mut rig = Rig::paper_binned(2);
    let options = SimOptions {
        duration_s: 0.3,
        rate_hz: 50.0,
        frames_per_marker: 0,
        ..SimOptions::default()
    };
    for c in &mut rig.cameras {
        c.gain_e_per_dn = Some(options.sensor_model().gain_e_per_dn);
    }
    let sim = dir.join("sim.mcap");
    let truth = simulate(
        &rig,
        &options,
        &sim,
        &dir.join("sim.truth.json"),
        false,
        &mut |_| {},
    )
    .unwrap();
    let cut = dir.join("cut.mcap");
    let rec = Recording::open(&sim).unwrap();
    let mut w = RecordingWriter::create(&cut, WriterOptions::default()).unwrap();
    let mut frame_of = std::collections::BTreeMap::new();
    for m in rec.messages(&MessageFilter::all()).unwrap() {
        let m = m.unwrap();
        let n = frame_of.len();
        let k = *frame_of.entry(m.log_time).or_insert(n);
        if k == 3 && m.topic() == "/cam2/image" {
            continue;
        }
        match decode(&m).unwrap() {
            Decoded::Image(i) => w.write_ros2(m.topic(), m.log_time, m.log_time, &i),
            other => panic!("only raw images in the simulated recording: {other:?}"),
        }
        .unwrap();
    }
    w.finish().unwrap();
    let cams = rig.cameras.iter().map(|c| c.model.unwrap()).collect();
    (rig, cams, cut, truth.frames.len())
}

fn run(rig: &Rig, cams: &[Camera], rec: &Path, opts: &PipelineOptions) -> Vec<FrameRecord> {
    let mut out = Vec::new();
    process_recording(
        rig,
        cams,
        rec,
        opts,
        &mut |r| {
            out.push(r.clone());
            Ok(())
        },
        &mut |_| {},
    )
    .unwrap();
    out
}

#[test]
fn frame_records_do_not_depend_on_the_pool_size() {
    let dir = tempfile::tempdir().unwrap();
    let (rig, cams, rec, frames) = recording(dir.path());
    // Batches of 2 frames per thread: several batches whatever the thread count.
    let caller_pool = PipelineOptions {
        threads: 0,
        frames_per_worker: 2,
        ..PipelineOptions::for_rig(&rig)
    };
    let on = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| run(&rig, &cams, &rec, &caller_pool))
    };
    let one = on(1);
    let three = on(3);
    let own = run(
        &rig,
        &cams,
        &rec,
        &PipelineOptions {
            threads: 2,
            ..caller_pool
        },
    );
    assert_eq!(one.len(), frames);
    assert_eq!(
        one[3].result,
        Err(FrameError::Incomplete {
            missing: vec!["cam2".into()]
        })
    );
    assert!(one.iter().filter(|r| r.result.is_ok()).count() >= frames / 2);
    for (name, other) in [("3 threads", &three), ("a pool of 2 of its own", &own)] {
        assert_eq!(&one, other, "{name}");
        // To the bit: Debug tells -0.0 from 0.0 and prints every float to round-trip.
        assert_eq!(format!("{one:?}"), format!("{other:?}"), "{name}");
    }
}
