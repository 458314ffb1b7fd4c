//! The recording-to-attitude pipeline on simulated recordings, including damaged ones: frames
//! with an undecodable image, a missing camera or an extra image are reported and skipped (or
//! stop the run, as asked), and the result does not depend on the number of threads.

use gyrocal_core::attitude::euler_to_matrix;
use gyrocal_core::camera::Camera;
use gyrocal_core::rotation::log_so3;
use gyrocal_io::files::rig::Rig;
use gyrocal_io::pipeline::{
    FrameError, FrameRecord, OnError, PipelineError, PipelineOptions, process_recording,
};
use gyrocal_mcap::{
    CompressedImage, Decoded, MessageFilter, Recording, RecordingWriter, WriterOptions, decode,
};
use gyrocal_sim::{SimOptions, Truth, simulate};
use std::path::Path;

fn simulated(dir: &Path) -> (Rig, Vec<Camera>, Truth) {
    let mut rig = Rig::paper_binned(2);
    let options = SimOptions {
        duration_s: 0.12,
        rate_hz: 50.0,
        frames_per_marker: 0,
        ..SimOptions::default()
    };
    for c in &mut rig.cameras {
        c.gain_e_per_dn = Some(options.sensor_model().gain_e_per_dn);
    }
    let truth = simulate(
        &rig,
        &options,
        &dir.join("sim.mcap"),
        &dir.join("sim.truth.json"),
        false,
        &mut |_| {},
    )
    .unwrap();
    let cams = rig.cameras.iter().map(|c| c.model.unwrap()).collect();
    (rig, cams, truth)
}

fn options(rig: &Rig, threads: usize, on_error: OnError) -> PipelineOptions {
    PipelineOptions {
        threads,
        frames_per_worker: 2,
        on_error,
        ..PipelineOptions::for_rig(rig)
    }
}

fn run(
    rig: &Rig,
    cams: &[Camera],
    rec: &Path,
    opts: &PipelineOptions,
) -> Result<Vec<FrameRecord>, PipelineError> {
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
    )?;
    Ok(out)
}

/// Copies `from` to `to`, letting `edit(frame index, camera topic, message)` keep, drop or
/// replace each image.
fn rewrite(from: &Path, to: &Path, edit: &dyn Fn(usize, &str, Decoded) -> Vec<Decoded>) {
    let rec = Recording::open(from).unwrap();
    let mut w = RecordingWriter::create(to, WriterOptions::default()).unwrap();
    let mut frame_of = std::collections::BTreeMap::new();
    for m in rec.messages(&MessageFilter::all()).unwrap() {
        let m = m.unwrap();
        let n = frame_of.len();
        let k = *frame_of.entry(m.log_time).or_insert(n);
        for d in edit(k, m.topic(), decode(&m).unwrap()) {
            match d {
                Decoded::Image(i) => w.write_ros2(m.topic(), m.log_time, m.log_time, &i),
                Decoded::CompressedImage(i) => w.write_ros2(m.topic(), m.log_time, m.log_time, &i),
                _ => unreachable!("only images in the simulated recording without markers"),
            }
            .unwrap();
        }
    }
    w.finish().unwrap();
}

#[test]
fn poses_agree_with_the_truth_and_do_not_depend_on_threads() {
    let dir = tempfile::tempdir().unwrap();
    let (rig, cams, truth) = simulated(dir.path());
    let rec = dir.path().join("sim.mcap");
    let one = run(&rig, &cams, &rec, &options(&rig, 1, OnError::Skip)).unwrap();
    let all = run(&rig, &cams, &rec, &options(&rig, 3, OnError::Skip)).unwrap();
    assert_eq!(one, all);
    assert_eq!(one.len(), truth.frames.len());
    let mut posed = 0;
    for (r, t) in one.iter().zip(&truth.frames) {
        assert_eq!(r.stamp_ns, i128::from(t.stamp_ns));
        let Ok(a) = &r.result else { continue };
        posed += 1;
        let [y, p, q] = t.angles_rad;
        let e = log_so3(&(a.pose.attitude.matrix.transpose() * euler_to_matrix(y, p, q)));
        let c = a.pose.attitude.rotation_covariance;
        let nse = e.dot(&(c.try_inverse().unwrap() * e));
        assert!(nse < 30.0, "frame {}: NSE {nse}", r.index);
    }
    assert!(posed >= 4, "{posed} of {} posed", one.len());
}

#[test]
fn damaged_frames_are_reported_and_skipped_or_stop_the_run() {
    let dir = tempfile::tempdir().unwrap();
    let (rig, cams, truth) = simulated(dir.path());
    let bad = dir.path().join("bad.mcap");
    // cam1's images become PNG (sensor_msgs/msg/CompressedImage), that of frame 1 truncated;
    // frame 3: cam2's image is missing; frame 4: cam3's image comes twice.
    rewrite(
        &dir.path().join("sim.mcap"),
        &bad,
        &|k, topic, d| match (k, topic, d) {
            (_, "/cam1/image", Decoded::Image(i)) => {
                let mut png =
                    CompressedImage::png_from_grey(i.header.clone(), &i.to_grey().unwrap())
                        .unwrap();
                if k == 1 {
                    png.data.truncate(png.data.len() / 2);
                }
                vec![Decoded::CompressedImage(png)]
            }
            (3, "/cam2/image", _) => vec![],
            (4, "/cam3/image", d) => vec![d.clone(), d],
            (_, _, d) => vec![d],
        },
    );
    let out = run(&rig, &cams, &bad, &options(&rig, 0, OnError::Skip)).unwrap();
    assert_eq!(out.len(), truth.frames.len(), "every frame is reported");
    match &out[1].result {
        Err(FrameError::Decode(m)) => {
            assert!(m.contains("topic /cam1/image, message 1"), "{m}")
        }
        other => panic!("frame 1: {other:?}"),
    }
    assert_eq!(
        out[3].result,
        Err(FrameError::Incomplete {
            missing: vec!["cam2".into()]
        })
    );
    assert_eq!(
        out[4].result,
        Err(FrameError::Duplicate {
            camera: "cam3".into()
        })
    );
    for k in [0, 2, 5] {
        assert!(out[k].result.is_ok(), "frame {k}: {:?}", out[k].result);
    }
    match run(&rig, &cams, &bad, &options(&rig, 0, OnError::Stop)) {
        Err(PipelineError::Frame { stamp_ns, reason }) => {
            assert_eq!(stamp_ns, i128::from(truth.frames[1].stamp_ns));
            assert!(reason.to_string().contains("/cam1/image"), "{reason}");
        }
        other => panic!("expected a stop at frame 1, got {other:?}"),
    }
}

#[test]
fn wrong_camera_count_and_sensor_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let (rig, cams, _) = simulated(dir.path());
    let rec = dir.path().join("sim.mcap");
    let err = run(&rig, &cams[..3], &rec, &options(&rig, 0, OnError::Skip)).unwrap_err();
    assert!(err.to_string().contains("3 camera models"), "{err}");
    // A calibration for another sensor size: every frame says so.
    let mut other = cams.clone();
    other[0].sensor.width = 320;
    other[0].sensor.ncx = 320.0;
    other[0].sensor.nfx = 320.0;
    let out = run(&rig, &other, &rec, &options(&rig, 0, OnError::Skip)).unwrap();
    match &out[0].result {
        Err(FrameError::Decode(m)) => assert!(m.contains("640 x 512") && m.contains("320"), "{m}"),
        other => panic!("{other:?}"),
    }
}

#[test]
fn lit_markers_announced_in_json_are_read_as_in_cdr() {
    use gyrocal_io::pipeline::markers::marker_observations;
    use gyrocal_mcap::schemas::{LIT_MARKER_JSON_SCHEMA, LIT_MARKER_SCHEMA, LitMarker};
    let dir = tempfile::tempdir().unwrap();
    let rig = Rig::paper_binned(8);
    let options = SimOptions {
        duration_s: 0.02,
        rate_hz: 50.0,
        ..SimOptions::default()
    };
    let cdr = dir.path().join("cdr.mcap");
    simulate(
        &rig,
        &options,
        &cdr,
        &dir.path().join("t.json"),
        false,
        &mut |_| {},
    )
    .unwrap();
    // The same recording with the announcements as a lab's own recorder might write them.
    let json = dir.path().join("json.mcap");
    let rec = Recording::open(&cdr).unwrap();
    let mut w = RecordingWriter::create(&json, WriterOptions::default()).unwrap();
    let mut announced = 0;
    for m in rec.messages(&MessageFilter::all()).unwrap() {
        let m = m.unwrap();
        if m.topic() == rig.topics.marker {
            let lit = LitMarker::decode(&m).unwrap();
            w.write_json(
                m.topic(),
                LIT_MARKER_SCHEMA,
                LIT_MARKER_JSON_SCHEMA,
                m.log_time,
                m.log_time,
                &lit,
            )
            .unwrap();
            announced += 1;
        } else if let Decoded::Image(i) = decode(&m).unwrap() {
            w.write_ros2(m.topic(), m.log_time, m.log_time, &i).unwrap();
        }
    }
    w.finish().unwrap();
    assert!(announced > 20);
    let a = marker_observations(&rig, &cdr).unwrap();
    assert!(a.iter().all(|c| c.ids.len() > 10), "{a:?}");
    assert_eq!(marker_observations(&rig, &json).unwrap(), a);
}
