//! The whole per-frame path, from the four spots' pixels in four calibrated cameras to the
//! model's pose and its covariance, makes no heap allocation: undistortion and optimal
//! triangulation of each spot, then the optimal attitude and the position.
//!
//! One test in this file, with a counting global allocator that counts this thread only.

#[path = "rig/mod.rs"]
mod rig;

use gyrocal_core::attitude::{
    AttitudeOptions, SpotFrame, estimate_pose, euler_to_matrix, screen_spots,
};
use gyrocal_core::triangulation::{Observation, TriangulationOptions, triangulate_optimal};
use nalgebra::{Matrix3, Vector3};

mod counting_alloc;

use counting_alloc::{Counting, allocations};

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn pixels_to_pose_makes_no_heap_allocation() {
    let deg = std::f64::consts::PI / 180.0;
    let b = euler_to_matrix(20.0 * deg, -12.0 * deg, 15.0 * deg);
    let options = AttitudeOptions::default();
    let truth = screen_spots(
        &b,
        &Vector3::new(30.0, -50.0, 100.0),
        0.0,
        &options.geometry,
        rig::SCREEN_X,
    )
    .unwrap();
    let (c2, c1) = (rig::cameras_for_screen2(), rig::cameras_for_screen1());
    // A1, B1 on screen 1 (seen by the cameras beside screen 2) and A2, B2 on screen 2.
    let watchers = [&c1, &c2, &c1, &c2];
    let pixels: Vec<[nalgebra::Vector2<f64>; 2]> = (0..4)
        .map(|k| {
            [
                rig::pixel(&watchers[k][0], &truth[k]),
                rig::pixel(&watchers[k][1], &truth[k]),
            ]
        })
        .collect();

    let before = allocations();
    let mut spots = [Vector3::zeros(); 4];
    let mut covs = [Matrix3::zeros(); 4];
    for k in 0..4 {
        let obs = [
            Observation::new(&watchers[k][0], pixels[k][0]),
            Observation::new(&watchers[k][1], pixels[k][1]),
        ];
        let t = triangulate_optimal(&obs, &TriangulationOptions::default()).unwrap();
        spots[k] = t.point;
        covs[k] = t.covariance;
    }
    let pose = estimate_pose(&SpotFrame::new(spots, covs), &options).unwrap();
    let after = allocations();

    assert_eq!(
        after - before,
        0,
        "the per-frame path allocated {} times",
        after - before
    );
    let err = (pose.attitude.matrix - b).amax();
    assert!(err < 1e-9, "attitude error {err}");
    assert!(pose.attitude.euler_covariance.is_some());
}
