//! The per-frame attitude path and the batch function allocate nothing.
//!
//! A counting global allocator wraps `System`; it counts only allocations made on this test's
//! thread while the counter is armed, so the test harness's own threads do not interfere.
//! This file has exactly one test so that nothing else runs in the process meanwhile.

use gyrocal_core::attitude::{
    AttitudeError, AttitudeOptions, BeamGeometry, Method, Pose, SpotFrame, estimate_attitude,
    estimate_pose, estimate_poses, estimate_position, euler_to_matrix, screen_spots,
};
use nalgebra::{Matrix3, Vector3};

mod counting_alloc;

use counting_alloc::{Counting, allocations};

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Runs `f` and returns its result with the allocations it made on this thread.
fn armed<T>(f: impl FnOnce() -> T) -> (T, usize) {
    let before = allocations();
    let out = f();
    (out, allocations() - before)
}

#[test]
fn attitude_paths_make_no_heap_allocations() {
    let g = BeamGeometry::paper();
    // Frames prepared before arming: noisy-looking (perturbed) spots at several attitudes,
    // anisotropic covariances, and one bad frame so the error path is exercised too.
    let mut frames = Vec::new();
    for k in 0..32 {
        let t = k as f64 * 0.1;
        let b = euler_to_matrix(0.7 * t.sin(), 0.4 * t.cos(), 0.6 * (2.0 * t).sin());
        let mut spots =
            screen_spots(&b, &Vector3::new(5.0, -8.0, 1500.0), 100.0, &g, 3500.0).unwrap();
        for (i, s) in spots.iter_mut().enumerate() {
            s[i % 3] += 0.05 * ((k + i) as f64).sin();
        }
        let c = Matrix3::new(0.012, 0.001, 0.0, 0.001, 0.01, 0.0, 0.0, 0.0, 0.009);
        frames.push(SpotFrame::new(spots, [c; 4]));
    }
    frames[5].spots[0].z = f64::NAN;
    let mut out: Vec<Result<Pose, AttitudeError>> =
        vec![Err(AttitudeError::SingularInformation { what: "unset" }); frames.len()];
    let opts = AttitudeOptions::default();
    let paper = AttitudeOptions {
        method: Method::Paper,
        ..opts
    };
    let fixed_h = AttitudeOptions {
        separation_mm: Some(100.0),
        ..opts
    };
    let f = frames[0];

    let ((att, pos, pose, pose_p, pose_h, ok), n) = armed(|| {
        let att = estimate_attitude(&f, &opts);
        let pos = att
            .as_ref()
            .ok()
            .map(|a| estimate_position(&f, a, &g, None));
        let pose = estimate_pose(&f, &opts);
        let pose_p = estimate_pose(&f, &paper);
        let pose_h = estimate_pose(&f, &fixed_h);
        let ok = estimate_poses(&frames, &opts, &mut out);
        (att, pos, pose, pose_p, pose_h, ok)
    });
    assert_eq!(n, 0, "{n} heap allocations in the attitude path");
    // The armed code really ran.
    assert!(
        att.is_ok() && pos.unwrap().is_ok() && pose.is_ok() && pose_p.is_ok() && pose_h.is_ok()
    );
    assert_eq!(ok, Ok(frames.len() - 1));
    assert!(matches!(
        out[5],
        Err(AttitudeError::NonFiniteSpot { spot: "A1" })
    ));
    // The counter works.
    let (_, n) = armed(|| std::hint::black_box(vec![1u8; 16]));
    assert_eq!(n, 1);
}
