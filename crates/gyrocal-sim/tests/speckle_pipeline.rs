//! The rendered pipeline on speckled spots: a short recording (80 frames) of the binned paper
//! rig with a speckle contrast of 0.3, its attitude from the images with the true cameras, with
//! and without the gain in the rig. With the gain given the centroids' covariance grows with
//! the speckle's noise, so the frames stay posed (at least 95 % of those with every spot seen)
//! and the attitude's reported covariance stays honest (mean rotation NSE near 3). Run with
//! `--nocapture` for the numbers of both.

use gyrocal_core::attitude::euler_to_matrix;
use gyrocal_core::camera::Camera;
use gyrocal_core::rotation::log_so3;
use gyrocal_io::files::rig::Rig;
use gyrocal_io::pipeline::{PipelineOptions, process_recording};
use gyrocal_sim::{SimOptions, Truth, simulate};
use std::path::Path;

/// Frames posed, frames with every spot seen, and the mean rotation NSE of the posed frames.
fn attitude(rig: &Rig, cams: &[Camera], rec: &Path, truth: &Truth) -> (usize, usize, f64) {
    let mut records = Vec::new();
    process_recording(
        rig,
        cams,
        rec,
        &PipelineOptions::for_rig(rig),
        &mut |r| {
            records.push(r.clone());
            Ok(())
        },
        &mut |_| {},
    )
    .unwrap();
    assert_eq!(records.len(), truth.frames.len());
    let (mut posed, mut seen, mut nse) = (0, 0, 0.0);
    let mut first_failure = None;
    for (r, t) in records.iter().zip(&truth.frames) {
        let all_seen =
            (0..4).all(|s| t.on_screen[s] && t.pixels.values().any(|px| px[s].is_some()));
        seen += usize::from(all_seen);
        let a = match &r.result {
            Ok(a) => a,
            Err(e) => {
                if all_seen && first_failure.is_none() {
                    first_failure = Some(format!("frame {}: {e}", r.index));
                }
                continue;
            }
        };
        posed += usize::from(all_seen);
        let [y, p, q] = t.angles_rad;
        let e = log_so3(&(a.pose.attitude.matrix.transpose() * euler_to_matrix(y, p, q)));
        let c = a.pose.attitude.rotation_covariance;
        nse += e.dot(&(c.try_inverse().unwrap() * e));
    }
    if let Some(f) = first_failure {
        println!("first frame lost: {f}");
    }
    let n = records.iter().filter(|r| r.result.is_ok()).count();
    (posed, seen, nse / n.max(1) as f64)
}

#[test]
fn speckled_spots_cost_precision_not_frames() {
    let dir = tempfile::tempdir().unwrap();
    let options = SimOptions {
        seed: 18,
        duration_s: 1.6,
        rate_hz: 50.0,
        frames_per_marker: 0,
        speckle_contrast: 0.3,
        speckle_grain_px: 1.0,
        ..SimOptions::default()
    };
    let rig = Rig::paper_binned(2);
    let rec = dir.path().join("speckle.mcap");
    let truth = simulate(
        &rig,
        &options,
        &rec,
        &dir.path().join("speckle.truth.json"),
        false,
        &mut |_| {},
    )
    .unwrap();
    let cams: Vec<Camera> = rig.cameras.iter().map(|c| c.model.unwrap()).collect();
    let mut with_gain = rig.clone();
    for c in &mut with_gain.cameras {
        c.gain_e_per_dn = Some(options.sensor_model().gain_e_per_dn);
    }
    let runs: Vec<_> = [("gain given", &with_gain), ("gain not given", &rig)]
        .into_iter()
        .map(|(name, rig)| (name, attitude(rig, &cams, &rec, &truth)))
        .collect();
    for (name, (posed, seen, nse)) in &runs {
        println!(
            "{name}: {posed} of {seen} frames with every spot seen posed, mean rotation NSE \
             {nse:.2}"
        );
    }
    // With the gain given: the frames posed and the attitude's covariance honest. The mean of
    // 80 chi-square(3) NSEs is 3 +- 0.27 were the frames independent; the frames share their
    // spots' slowly changing shapes, hence a band of 30 %. Without the gain the undersampled
    // spots (sigma about 1 px) often hide their speckle from the shot-noise estimate: printed,
    // not yet asserted (docs/pipeline.md, "Speckle").
    let (posed, seen, nse) = runs[0].1;
    assert!(seen >= 60, "{seen} frames with every spot seen");
    assert!(
        posed * 100 >= seen * 95,
        "gain given: {posed} of {seen} posed"
    );
    assert!(
        (nse / 3.0 - 1.0).abs() < 0.3,
        "gain given: mean rotation NSE {nse}"
    );
}

#[test]
fn speckled_footprints_of_oblique_beams_stay_posed() {
    // The beams' footprints stretched by their incidence, with speckle, the gain given. (With
    // a background ramp of 40 DN across the images as well, `background_ramp_dn: 40.0`, only 14
    // of 80 frames are posed: the background's noise estimate takes the ramp within a tile for
    // noise; see docs/pipeline.md.)
    let dir = tempfile::tempdir().unwrap();
    let options = SimOptions {
        seed: 19,
        duration_s: 1.6,
        rate_hz: 50.0,
        frames_per_marker: 0,
        beam_footprint: true,
        speckle_contrast: 0.3,
        speckle_grain_px: 1.0,
        ..SimOptions::default()
    };
    let mut rig = Rig::paper_binned(2);
    for c in &mut rig.cameras {
        c.gain_e_per_dn = Some(options.sensor_model().gain_e_per_dn);
    }
    let rec = dir.path().join("oblique.mcap");
    let truth = simulate(
        &rig,
        &options,
        &rec,
        &dir.path().join("oblique.truth.json"),
        false,
        &mut |_| {},
    )
    .unwrap();
    let cams: Vec<Camera> = rig.cameras.iter().map(|c| c.model.unwrap()).collect();
    let (posed, seen, nse) = attitude(&rig, &cams, &rec, &truth);
    println!(
        "footprints, speckle 0.3, gain given: {posed} of {seen} frames with every spot seen \
         posed, mean rotation NSE {nse:.2}"
    );
    assert!(seen >= 60, "{seen} frames with every spot seen");
    assert!(posed * 100 >= seen * 95, "{posed} of {seen} posed");
    assert!((nse / 3.0 - 1.0).abs() < 0.3, "mean rotation NSE {nse}");
}
