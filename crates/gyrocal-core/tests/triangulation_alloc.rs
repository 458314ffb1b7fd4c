//! Proves that triangulation makes no heap allocation: a counting global allocator records
//! every allocation made on this thread while the per-spot and batch solvers run.
//!
//! One test in this file, so no other test's allocations can interleave.

#[path = "rig/mod.rs"]
mod rig;

use gyrocal_core::triangulation::{
    Observation, SpotInfo, SpotStatus, TriangulationOptions, triangulate_batch, triangulate_linear,
    triangulate_linear_batch, triangulate_optimal,
};
use nalgebra::{Matrix2, Vector2};

mod counting_alloc;

use counting_alloc::{Counting, allocations};

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn triangulation_makes_no_heap_allocation() {
    // Inputs are prepared (and may allocate) before counting starts.
    let cams = rig::cameras_for_screen2();
    let spots = rig::screen_grid(rig::SCREEN_X, 8, 8, 0.9);
    let mut pixels = vec![[0.0; 2]; spots.len() * 2];
    for (s, p) in spots.iter().enumerate() {
        for (c, cam) in cams.iter().enumerate() {
            let q = rig::pixel(cam, p);
            let wobble = 0.1 * (((s * 7 + c * 3) % 5) as f64 - 2.0);
            pixels[2 * s + c] = [q.x + wobble, q.y - 0.5 * wobble];
        }
    }
    pixels[2 * 9][1] = f64::NAN; // one failing spot: the error path must not allocate either
    let covs = vec![[[0.01, 0.002], [0.002, 0.02]]; pixels.len()];
    let mut points = vec![[0.0; 3]; spots.len()];
    let mut covariances = vec![[[0.0; 3]; 3]; spots.len()];
    let mut status: Vec<SpotStatus> = vec![
        Ok(SpotInfo {
            rms_px: 0.0,
            chi2: 0.0,
            iterations: 0
        });
        spots.len()
    ];
    let mut linear_status = vec![Ok(()); spots.len()];
    let free = TriangulationOptions::default();
    let on_plane = TriangulationOptions {
        plane: Some(rig::screen2()),
        ..free
    };

    let before = allocations();
    let mut solved = 0;
    for options in [&free, &on_plane] {
        let summary = triangulate_batch(
            &cams,
            &pixels,
            Some(&covs),
            options,
            &mut points,
            &mut covariances,
            Some(&mut status),
        )
        .unwrap();
        solved += summary.solved;
        let summary = triangulate_batch(
            &cams,
            &pixels,
            None,
            options,
            &mut points,
            &mut covariances,
            None,
        )
        .unwrap();
        solved += summary.solved;
        let summary = triangulate_linear_batch(
            &cams,
            &pixels,
            options,
            &mut points,
            Some(&mut linear_status),
        )
        .unwrap();
        solved += summary.solved;
        for s in 0..spots.len() {
            let obs = [
                Observation::new(&cams[0], Vector2::from(pixels[2 * s]))
                    .with_covariance(Matrix2::new(0.01, 0.002, 0.002, 0.02)),
                Observation::new(&cams[1], Vector2::from(pixels[2 * s + 1])),
            ];
            if triangulate_optimal(&obs, options).is_ok() {
                solved += 1;
            }
            if triangulate_optimal(&obs[..1], options).is_ok() {
                solved += 1;
            }
            if triangulate_linear(&obs).is_ok() {
                solved += 1;
            }
        }
    }
    let during = allocations() - before;
    assert_eq!(during, 0, "{during} heap allocations while triangulating");
    // 63 good spots, each solved by 2 optimal batches, the linear batch, the two-camera
    // optimal and the linear method under both options, plus the one-camera optimal on the
    // plane (without it: an error).
    assert_eq!(solved, 2 * 5 * 63 + 63, "{solved}");
    assert!(status[9].is_err() && status[10].is_ok());
    assert!(linear_status[9].is_err() && linear_status[10].is_ok());
    // The counter does count.
    let before = allocations();
    let v = std::hint::black_box(vec![0u8; 16]);
    assert!(allocations() > before && v.len() == 16);
}
