//! Spot association makes no heap allocation: the stereo pairing, single-camera spots, the two
//! joins' attitude fits, both labelling rules and the error paths.
//!
//! One test in this file, with a counting global allocator that counts this thread only.

#[path = "rig/mod.rs"]
mod rig;

use gyrocal_core::association::{
    AssociationError, AssociationOptions, Labelling, PixelSpot, ScreenGeometry, ScreenViews, View,
    associate_frame,
};
use gyrocal_core::attitude::{BeamGeometry, euler_to_matrix, screen_spots};
use nalgebra::{Matrix2, Vector3};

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

fn screen_geometry(x: f64, normal: Vector3<f64>) -> ScreenGeometry {
    ScreenGeometry {
        centre: Vector3::new(x, 0.0, 0.5 * rig::HEIGHT),
        normal,
        horizontal: Vector3::y(),
        vertical: Vector3::z(),
        half_width_mm: rig::HALF_WIDTH,
        half_height_mm: 0.5 * rig::HEIGHT,
    }
}

/// The two screens with their cameras.
fn pair<'a>(
    g1: ScreenGeometry,
    g2: ScreenGeometry,
    a: &'a [View<'a>],
    b: &'a [View<'a>],
) -> [ScreenViews<'a>; 2] {
    [
        ScreenViews {
            screen: g1,
            views: a,
        },
        ScreenViews {
            screen: g2,
            views: b,
        },
    ]
}

#[test]
fn association_makes_no_heap_allocation() {
    let deg = std::f64::consts::PI / 180.0;
    let b = euler_to_matrix(20.0 * deg, -12.0 * deg, 15.0 * deg);
    let truth = screen_spots(
        &b,
        &Vector3::new(30.0, -50.0, 3000.0),
        100.0,
        &BeamGeometry::paper(),
        rig::SCREEN_X,
    )
    .unwrap();
    let cams = [rig::cameras_for_screen1(), rig::cameras_for_screen2()];
    let blob = |s: usize, v: usize, p: &Vector3<f64>| PixelSpot {
        pixel: rig::pixel(&cams[s][v], p),
        covariance: Matrix2::identity() * 0.0025,
    };
    // Screen 1 holds A1, B1 (spots 0, 2), screen 2 A2, B2 (spots 1, 3); blobs in reverse order.
    let full = [0, 1].map(|s| [0, 1].map(|v| [blob(s, v, &truth[s + 2]), blob(s, v, &truth[s])]));
    // Spot B2 hidden from screen 2's second camera; a stray blob in screen 1's first camera.
    let hidden = [blob(1, 1, &truth[1])];
    let stray = [
        full[0][0][0],
        full[0][0][1],
        blob(0, 0, &Vector3::new(-rig::SCREEN_X, 2500.0, 5200.0)),
    ];
    let g1 = screen_geometry(-rig::SCREEN_X, Vector3::x());
    let g2 = screen_geometry(rig::SCREEN_X, -Vector3::x());
    let views = |s: usize| {
        [0, 1].map(|v| View {
            camera: &cams[s][v],
            spots: &full[s][v],
        })
    };
    let (v1, v2) = (views(0), views(1));
    let v2_hidden = [
        v2[0],
        View {
            camera: &cams[1][1],
            spots: &hidden,
        },
    ];
    let v1_stray = [
        View {
            camera: &cams[0][0],
            spots: &stray,
        },
        v1[1],
    ];
    let frame = |a, b| pair(g1, g2, a, b);
    let options = AssociationOptions::default();
    let sideways = AssociationOptions {
        min_upright: 0.99,
        ..options
    };

    let (stereo, n_stereo) = armed(|| associate_frame(&frame(&v1, &v2), &options, None));
    let (mono, n_mono) = armed(|| associate_frame(&frame(&v1, &v2_hidden), &options, None));
    let (extra, n_extra) = armed(|| associate_frame(&frame(&v1_stray, &v2), &options, None));
    let (cont, n_cont) = armed(|| associate_frame(&frame(&v1, &v2), &sideways, Some(&b)));
    let (undecided, n_undecided) = armed(|| associate_frame(&frame(&v1, &v2), &sideways, None));

    for (what, n) in [
        ("two-camera frame", n_stereo),
        ("single-camera spot", n_mono),
        ("extra blob", n_extra),
        ("continuity", n_cont),
        ("ambiguous labels", n_undecided),
    ] {
        assert_eq!(n, 0, "{what}: associate_frame allocated {n} times");
    }
    let stereo = stereo.unwrap();
    assert!((stereo.pose.attitude.matrix - b).amax() < 1e-8);
    assert_eq!(stereo.labelling, Labelling::Upright);
    let mono = mono.unwrap();
    assert!(mono.sources[3].mono && !mono.sources[1].mono);
    assert!((mono.pose.attitude.matrix - b).amax() < 1e-8);
    // Both of screen 1's spots paired: the stray blob is set aside, the pose unchanged.
    let extra = extra.unwrap();
    assert_eq!(extra.stray_blobs, [1, 0]);
    assert!((extra.pose.attitude.matrix - b).amax() < 1e-8);
    let cont = cont.unwrap();
    assert_eq!(cont.labelling, Labelling::Continuity);
    assert!((cont.pose.attitude.matrix - b).amax() < 1e-8);
    assert!(matches!(
        undecided,
        Err(AssociationError::AmbiguousLabels { .. })
    ));
}
