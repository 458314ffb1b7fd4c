//! Spot association on the paper's rig: blobs in the four cameras (in any order) back to the
//! spots `[A1, A2, B1, B2]` and the pose, and every way a frame can fail to associate.
//!
//! Screen 1 (`x = -3500`, spots A1, B1) is watched by `rig::cameras_for_screen1()`, screen 2
//! (`x = +3500`, spots A2, B2) by `rig::cameras_for_screen2()`. Spots come from
//! `attitude::screen_spots`, pixels from `Camera::project`.

#[path = "rig/mod.rs"]
mod rig;

use gyrocal_core::Camera;
use gyrocal_core::association::{
    AssociatedFrame, AssociationError, AssociationOptions, Labelling, MAX_VIEW_SPOTS, PixelSpot,
    ScreenGeometry, ScreenViews, View, associate_frame,
};
use gyrocal_core::attitude::{AttitudeError, BeamGeometry, euler_to_matrix, screen_spots};
use gyrocal_core::triangulation::{Observation, TriangulationOptions, triangulate_optimal};
use nalgebra::{Matrix2, Matrix3, Vector2, Vector3};
use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;

const DEG: f64 = std::f64::consts::PI / 180.0;
/// Pixel noise of the noisy round trip (px).
const SIGMA_PX: f64 = 0.05;
/// Blobs must lie this far inside the image (px).
const IMAGE_MARGIN: f64 = 5.0;
/// Spots must lie this far inside the screen's edges (mm).
const SCREEN_MARGIN: f64 = 20.0;
/// The screen of each spot `[A1, A2, B1, B2]`, as an index into `Scene::blobs` (0 = screen 1).
const SCREEN_OF: [usize; 4] = [0, 1, 0, 1];
/// Marks a blob that is none of the four spots.
const SPURIOUS: usize = usize::MAX;

fn screen_geometry(screen: usize) -> ScreenGeometry {
    let (x, normal) = if screen == 0 {
        (-rig::SCREEN_X, Vector3::x())
    } else {
        (rig::SCREEN_X, -Vector3::x())
    };
    ScreenGeometry {
        centre: Vector3::new(x, 0.0, 0.5 * rig::HEIGHT),
        normal,
        horizontal: Vector3::y(),
        vertical: Vector3::z(),
        half_width_mm: rig::HALF_WIDTH,
        half_height_mm: 0.5 * rig::HEIGHT,
    }
}

/// What the cameras saw in one frame, and which true spot each blob is.
struct Scene {
    /// The true spots `[A1, A2, B1, B2]` (mm).
    truth: [Vector3<f64>; 4],
    /// `[screen 1, screen 2]`, two cameras each.
    cameras: [[Camera; 2]; 2],
    /// Blobs per screen and camera.
    blobs: [[Vec<PixelSpot>; 2]; 2],
    /// For each blob, the index (0..4) of the true spot it is, or `SPURIOUS`.
    ids: [[Vec<usize>; 2]; 2],
}

fn blob(pixel: Vector2<f64>) -> PixelSpot {
    PixelSpot {
        pixel,
        covariance: Matrix2::identity() * (SIGMA_PX * SIGMA_PX),
    }
}

impl Scene {
    /// The spots of a model at attitude `(yaw, pitch, roll)`, origin `origin` and separation
    /// `h`, or `None` if a spot is off a screen or out of a camera's view.
    fn new(angles: [f64; 3], origin: Vector3<f64>, h: f64) -> Option<Scene> {
        let b = euler_to_matrix(angles[0], angles[1], angles[2]);
        let truth = screen_spots(&b, &origin, h, &BeamGeometry::paper(), rig::SCREEN_X).ok()?;
        let cameras = [rig::cameras_for_screen1(), rig::cameras_for_screen2()];
        let mut scene = Scene {
            truth,
            cameras,
            blobs: Default::default(),
            ids: Default::default(),
        };
        for (k, p) in truth.iter().enumerate() {
            let s = SCREEN_OF[k];
            if !inside(&screen_geometry(s), p, SCREEN_MARGIN) {
                return None;
            }
            for v in 0..2 {
                if !rig::visible(&scene.cameras[s][v], p, IMAGE_MARGIN) {
                    return None;
                }
                let px = rig::pixel(&scene.cameras[s][v], p);
                scene.blobs[s][v].push(blob(px));
                scene.ids[s][v].push(k);
            }
        }
        Some(scene)
    }

    /// Adds Gaussian noise of `SIGMA_PX` to every blob.
    fn add_noise(&mut self, rng: &mut StdRng) {
        for view in self.blobs.iter_mut().flatten() {
            for b in view {
                b.pixel += Vector2::new(
                    SIGMA_PX * rng.sample::<f64, _>(StandardNormal),
                    SIGMA_PX * rng.sample::<f64, _>(StandardNormal),
                );
            }
        }
    }

    /// Shuffles each camera's blobs (and their ids alike).
    fn shuffle(&mut self, rng: &mut StdRng) {
        for s in 0..2 {
            for v in 0..2 {
                let mut order: Vec<usize> = (0..self.blobs[s][v].len()).collect();
                order.shuffle(rng);
                self.blobs[s][v] = order.iter().map(|&i| self.blobs[s][v][i]).collect();
                self.ids[s][v] = order.iter().map(|&i| self.ids[s][v][i]).collect();
            }
        }
    }

    /// Removes the blob of spot `spot` from camera `view` of its screen.
    fn drop_blob(&mut self, spot: usize, view: usize) {
        let s = SCREEN_OF[spot];
        let i = self.ids[s][view].iter().position(|&k| k == spot).unwrap();
        self.blobs[s][view].remove(i);
        self.ids[s][view].remove(i);
    }

    /// Adds the image of `point` in camera `view` of `screen` as a spurious blob.
    fn add_blob(&mut self, screen: usize, view: usize, point: &Vector3<f64>) {
        assert!(rig::visible(
            &self.cameras[screen][view],
            point,
            IMAGE_MARGIN
        ));
        let px = rig::pixel(&self.cameras[screen][view], point);
        self.blobs[screen][view].push(blob(px));
        self.ids[screen][view].push(SPURIOUS);
    }

    fn associate(
        &self,
        options: &AssociationOptions,
        previous: Option<&Matrix3<f64>>,
    ) -> Result<AssociatedFrame, AssociationError> {
        self.associate_views([2, 2], options, previous)
    }

    /// Associates with only the first `views[s]` cameras of screen `s`.
    fn associate_views(
        &self,
        views: [usize; 2],
        options: &AssociationOptions,
        previous: Option<&Matrix3<f64>>,
    ) -> Result<AssociatedFrame, AssociationError> {
        let v = |s: usize| -> [View<'_>; 2] {
            [0, 1].map(|k| View {
                camera: &self.cameras[s][k],
                spots: &self.blobs[s][k],
            })
        };
        let (v1, v2) = (v(0), v(1));
        let screens = [
            ScreenViews {
                screen: screen_geometry(0),
                views: &v1[..views[0]],
            },
            ScreenViews {
                screen: screen_geometry(1),
                views: &v2[..views[1]],
            },
        ];
        associate_frame(&screens, options, previous)
    }

    /// Checks that every associated spot is the true one: right screen, right blob in each
    /// camera, and (if `tol_mm` is given) within `tol_mm` of the true point.
    fn check_labels(&self, frame: &AssociatedFrame, tol_mm: Option<f64>, what: &str) {
        for k in 0..4 {
            let s = SCREEN_OF[k];
            let src = &frame.sources[k];
            assert_eq!(usize::from(src.screen), s + 1, "{what}: spot {k} screen");
            for v in 0..2 {
                let expected = self.ids[s][v].iter().position(|&id| id == k);
                assert_eq!(
                    src.blobs[v].map(usize::from),
                    expected,
                    "{what}: spot {k}, camera {v}: blob index (ids {:?})",
                    self.ids[s][v]
                );
            }
            if let Some(tol) = tol_mm {
                let err = (frame.spots.spots[k] - self.truth[k]).norm();
                assert!(err < tol, "{what}: spot {k} is {err} mm from the truth");
            }
        }
    }
}

/// Whether `p` lies at least `margin` inside the screen's edges.
fn inside(screen: &ScreenGeometry, p: &Vector3<f64>, margin: f64) -> bool {
    let d = p - screen.centre;
    d.dot(&screen.horizontal).abs() <= screen.half_width_mm - margin
        && d.dot(&screen.vertical).abs() <= screen.half_height_mm - margin
        && d.dot(&screen.normal).abs() < 1e-6
}

/// A level-ish frame every camera sees, used by the failure tests.
fn nominal() -> Scene {
    Scene::new(
        [10.0 * DEG, -8.0 * DEG, 12.0 * DEG],
        Vector3::new(150.0, -200.0, 3000.0),
        120.0,
    )
    .expect("the nominal frame is in view")
}

fn wrap(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    (a + 0.5 * t).rem_euclid(t) - 0.5 * t
}

// ---------------------------------------------------------------------------------------------
// 1. Round trip
// ---------------------------------------------------------------------------------------------

/// The attitudes, origins and separations of the round trip that the cameras see.
fn round_trip_scenes() -> Vec<([f64; 3], Scene)> {
    let yaws = [-45.0, -30.0, -15.0, 0.0, 15.0, 30.0, 45.0];
    let pitches = [-30.0, -15.0, 0.0, 15.0, 30.0];
    let rolls = [-40.0, -20.0, 0.0, 20.0, 40.0];
    let origins = [
        Vector3::new(0.0, 0.0, 3000.0),
        Vector3::new(-900.0, 500.0, 2600.0),
        Vector3::new(700.0, -600.0, 3400.0),
    ];
    let separations = [0.0, 150.0, -250.0];
    let mut out = Vec::new();
    for &yaw in &yaws {
        for &pitch in &pitches {
            for &roll in &rolls {
                for (i, origin) in origins.iter().enumerate() {
                    // Every origin with its own separation, so all three occur.
                    let h = separations[i];
                    let angles = [yaw * DEG, pitch * DEG, roll * DEG];
                    if let Some(scene) = Scene::new(angles, *origin, h) {
                        out.push((angles, scene));
                    }
                }
            }
        }
    }
    out
}

#[test]
fn round_trip_over_the_paper_ranges() {
    let scenes = round_trip_scenes();
    // The grid's corners cannot all be in view (at yaw 45 deg a beam at 50 deg spans 8.3 m in
    // y between the screens, more than their 7 m), but most of it is, out to every range's end.
    assert!(scenes.len() >= 200, "only {} frames in view", scenes.len());
    for (i, range) in [45.0, 30.0, 40.0].iter().enumerate() {
        for sign in [-1.0, 1.0] {
            let extreme = sign * range * DEG;
            assert!(
                scenes.iter().any(|(a, _)| (a[i] - extreme).abs() < 1e-9),
                "no frame in view at angle {i} = {} deg",
                sign * range
            );
        }
    }

    let options = AssociationOptions::default();
    let mut rng = StdRng::seed_from_u64(0xA550C);
    let mut normalised = [Vec::new(), Vec::new(), Vec::new()];
    for (angles, mut scene) in scenes {
        let what = format!("angles {:?} deg", angles.map(|a| a / DEG));
        // Noise-free.
        scene.shuffle(&mut rng);
        let frame = scene
            .associate(&options, None)
            .unwrap_or_else(|e| panic!("{what}: {e}"));
        assert_eq!(frame.labelling, Labelling::Upright, "{what}");
        scene.check_labels(&frame, Some(1e-6), &what);
        let got = frame.pose.attitude.angles();
        for k in 0..3 {
            let err = wrap(got[k] - angles[k]);
            assert!(err.abs() < 1e-6, "{what}: angle {k} off by {err} rad");
        }
        assert!(frame.sources.iter().all(|s| !s.mono && s.chi2 < 1e-9));
        assert!(frame.rejected_join_chi2 > 1e3, "{what}: {frame:?}");

        // Noisy, reshuffled.
        scene.add_noise(&mut rng);
        scene.shuffle(&mut rng);
        let frame = scene
            .associate(&options, None)
            .unwrap_or_else(|e| panic!("{what}, noisy: {e}"));
        assert_eq!(frame.labelling, Labelling::Upright, "{what}, noisy");
        scene.check_labels(&frame, Some(5.0), &format!("{what}, noisy"));
        let got = frame.pose.attitude.angles();
        let std = frame.pose.attitude.std().expect("not at gimbal lock");
        for k in 0..3 {
            let z = wrap(got[k] - angles[k]) / std[k];
            assert!(
                z.abs() < 5.0,
                "{what}, noisy: angle {k} off by {z} sigma (std {} rad)",
                std[k]
            );
            normalised[k].push(z);
        }
    }
    // The reported std is the spread of the errors (not merely an upper bound on it).
    for (k, z) in normalised.iter().enumerate() {
        let rms = (z.iter().map(|v| v * v).sum::<f64>() / z.len() as f64).sqrt();
        assert!(
            (0.8..1.25).contains(&rms),
            "angle {k}: RMS normalised error {rms} over {} frames",
            z.len()
        );
    }
}

// ---------------------------------------------------------------------------------------------
// 2. Missing spots
// ---------------------------------------------------------------------------------------------

#[test]
fn a_spot_missing_in_both_cameras_is_reported() {
    let options = AssociationOptions::default();
    for spot in 0..4 {
        let mut scene = nominal();
        scene.drop_blob(spot, 0);
        scene.drop_blob(spot, 1);
        let screen = SCREEN_OF[spot] as u8 + 1;
        let e = scene.associate(&options, None).unwrap_err();
        assert!(
            matches!(e, AssociationError::MissingSpots { screen: s, found: 1, blobs: [1, 1], .. } if s == screen),
            "spot {spot}: {e:?}"
        );
    }
    // Both spots of screen 2 gone from one camera, and one of them from the other: the spot
    // the other camera still sees counts as found.
    let mut scene = nominal();
    scene.drop_blob(1, 0);
    scene.drop_blob(3, 0);
    scene.drop_blob(1, 1);
    let e = scene.associate(&options, None).unwrap_err();
    assert!(
        matches!(
            e,
            AssociationError::MissingSpots {
                screen: 2,
                found: 1,
                ..
            }
        ),
        "{e:?}"
    );
    // Nothing at all on screen 1.
    let mut scene = nominal();
    for view in 0..2 {
        scene.drop_blob(0, view);
        scene.drop_blob(2, view);
    }
    let e = scene.associate(&options, None).unwrap_err();
    assert_eq!(
        e,
        AssociationError::MissingSpots {
            screen: 1,
            found: 0,
            blobs: [0, 0],
            closest: None,
        }
    );
    assert!(e.to_string().contains("its cameras saw no blob"), "{e}");
}

#[test]
fn a_pair_that_fails_the_stereo_test_is_named_with_its_chi_square() {
    // Both of screen 1's spots moved 40 px in one camera: the blobs are found, and none pairs
    // with the other camera's; the message says which test the nearest pair failed, and by how
    // much, not that a spot was too faint.
    let options = AssociationOptions::default();
    let mut scene = nominal();
    let s = SCREEN_OF[0];
    for b in scene.blobs[s][0].iter_mut() {
        b.pixel.x += 40.0;
    }
    let e = scene.associate(&options, None).unwrap_err();
    match e {
        AssociationError::MissingSpots {
            screen: 1,
            blobs: [2, 2],
            closest: Some(m),
            ..
        } => {
            assert!(m.chi2 > options.max_stereo_chi2 || m.plane_distance_mm.abs() > 50.0);
        }
        other => panic!("{other:?}"),
    }
    let text = e.to_string();
    assert!(text.contains("its cameras saw 2 and 2 blobs"), "{text}");
    assert!(text.contains("failed the"), "{text}");
}

#[test]
fn a_spot_seen_by_one_camera_is_placed_on_the_screen() {
    let mut rng = StdRng::seed_from_u64(2);
    let options = AssociationOptions {
        flatness_mm: 2.5,
        ..AssociationOptions::default()
    };
    let truth_b = euler_to_matrix(10.0 * DEG, -8.0 * DEG, 12.0 * DEG);
    for spot in 0..4 {
        for view in 0..2 {
            let mut scene = nominal();
            scene.drop_blob(spot, view);
            scene.shuffle(&mut rng);
            let what = format!("spot {spot} hidden from camera {view}");
            let frame = scene
                .associate(&options, None)
                .unwrap_or_else(|e| panic!("{what}: {e}"));
            scene.check_labels(&frame, Some(1e-6), &what);
            assert!(
                (frame.pose.attitude.matrix - truth_b).amax() < 1e-8,
                "{what}"
            );
            for k in 0..4 {
                let src = &frame.sources[k];
                assert_eq!(src.mono, k == spot, "{what}: spot {k} mono");
                if k != spot {
                    continue;
                }
                assert_eq!(src.blobs[view], None, "{what}");
                assert!(src.blobs[1 - view].is_some(), "{what}");
                assert_eq!((src.chi2, src.plane_distance_mm), (0.0, 0.0), "{what}");
                let n = screen_geometry(SCREEN_OF[k]).normal;
                let c = frame.spots.covariances[k];
                let along = n.dot(&(c * n));
                assert!(
                    (along - 2.5 * 2.5).abs() < 1e-9,
                    "{what}: variance along the normal {along}"
                );
                // What remains is the camera's rank-2 in-plane part.
                let in_plane = c - n * n.transpose() * (2.5 * 2.5);
                assert!((in_plane * n).norm() < 1e-9, "{what}: {in_plane}");
                assert!((in_plane - in_plane.transpose()).amax() < 1e-12, "{what}");
                let eig = in_plane.symmetric_eigen().eigenvalues;
                let mut e: Vec<f64> = eig.iter().copied().collect();
                e.sort_by(f64::total_cmp);
                assert!(
                    e[0].abs() < 1e-9 && e[1] > 1e-4,
                    "{what}: eigenvalues {e:?}"
                );
                // ... and it is that camera's triangulation on the screen's plane.
                let seen = 1 - view;
                let s = SCREEN_OF[k];
                let i = src.blobs[seen].unwrap() as usize;
                let obs =
                    [
                        Observation::new(&scene.cameras[s][seen], scene.blobs[s][seen][i].pixel)
                            .with_covariance(scene.blobs[s][seen][i].covariance),
                    ];
                let plane = TriangulationOptions {
                    plane: Some(screen_geometry(s).plane()),
                    ..TriangulationOptions::default()
                };
                let t = triangulate_optimal(&obs, &plane).unwrap();
                let scale = t.covariance.amax();
                assert!(
                    (in_plane - t.covariance).amax() < 1e-9 * scale,
                    "{what}: {in_plane} vs {}",
                    t.covariance
                );
                assert!((frame.spots.spots[k] - t.point).norm() < 1e-9, "{what}");
            }
        }
    }
}

#[test]
fn a_screen_with_one_camera_uses_it_alone() {
    let options = AssociationOptions::default();
    let scene = nominal();
    let frame = scene.associate_views([2, 1], &options, None).unwrap();
    scene.check_labels_one_camera(&frame);
    assert_eq!(frame.labelling, Labelling::Upright);
    for k in 0..4 {
        assert_eq!(frame.sources[k].mono, SCREEN_OF[k] == 1, "spot {k}");
    }
    let truth = euler_to_matrix(10.0 * DEG, -8.0 * DEG, 12.0 * DEG);
    assert!((frame.pose.attitude.matrix - truth).amax() < 1e-8);

    let mut scene = nominal();
    scene.drop_blob(3, 0);
    let e = scene.associate_views([2, 1], &options, None).unwrap_err();
    assert!(
        matches!(
            e,
            AssociationError::MissingSpots {
                screen: 2,
                found: 1,
                ..
            }
        ),
        "{e:?}"
    );
}

impl Scene {
    /// `check_labels` for a frame whose screen 2 was watched by its first camera only.
    fn check_labels_one_camera(&self, frame: &AssociatedFrame) {
        for k in 0..4 {
            let s = SCREEN_OF[k];
            let src = &frame.sources[k];
            let expected = self.ids[s][0].iter().position(|&id| id == k);
            assert_eq!(src.blobs[0].map(usize::from), expected, "spot {k}");
            if s == 1 {
                assert_eq!(src.blobs[1], None, "spot {k}");
            }
            assert!((frame.spots.spots[k] - self.truth[k]).norm() < 1e-6);
        }
    }
}

// ---------------------------------------------------------------------------------------------
// 3. Extra blobs
// ---------------------------------------------------------------------------------------------

#[test]
fn a_blob_seen_by_one_camera_only_is_set_aside() {
    let options = AssociationOptions::default();
    let clean = nominal().associate(&options, None).unwrap();
    // Far from the spots (which are near y = -200 +- 900, z = 3000 +- 1500).
    let stray = [
        Vector3::new(-rig::SCREEN_X, 2500.0, 5200.0),
        Vector3::new(rig::SCREEN_X, -2600.0, 900.0),
    ];
    for screen in 0..2 {
        for view in 0..2 {
            let mut scene = nominal();
            scene.add_blob(screen, view, &stray[screen]);
            // Both of the screen's spots pair up in its two cameras: the blob left over is
            // not a spot (a screen has two), so it is set aside and counted, and the frame is
            // the same as without it.
            let frame = scene.associate(&options, None).unwrap();
            let mut expected = [0u8; 2];
            expected[screen] = 1;
            assert_eq!(
                frame.stray_blobs,
                expected,
                "screen {}, camera {view}",
                screen + 1
            );
            for k in 0..4 {
                assert!((frame.spots.spots[k] - clean.spots.spots[k]).norm() < 1e-9);
            }
            assert!((frame.pose.attitude.matrix - clean.pose.attitude.matrix).norm() < 1e-12);
        }
    }
    // A spot seen by one camera only leaves the stray blob indistinguishable from it.
    let mut scene = nominal();
    scene.add_blob(1, 0, &stray[1]);
    assert_eq!(
        scene.associate_views([2, 1], &options, None).unwrap_err(),
        AssociationError::ExtraBlobs {
            screen: 2,
            view: 0,
            blobs: 3,
            extra: 1
        }
    );
}

#[test]
fn a_third_real_spot_is_ambiguous() {
    let options = AssociationOptions::default();
    let third = Vector3::new(-rig::SCREEN_X, 2500.0, 5200.0);
    let mut scene = nominal();
    scene.add_blob(0, 0, &third);
    scene.add_blob(0, 1, &third);
    let mut rng = StdRng::seed_from_u64(3);
    scene.shuffle(&mut rng);
    // Three spots that each pair up in the two cameras: three ways of choosing two of them.
    assert_eq!(
        scene.associate(&options, None).unwrap_err(),
        AssociationError::AmbiguousStereo {
            screen: 1,
            readings: 3
        }
    );
    // With a single camera there is no telling which two of three blobs are the spots.
    let mut scene = nominal();
    scene.add_blob(1, 0, &Vector3::new(rig::SCREEN_X, -2600.0, 900.0));
    let err = scene.associate_views([2, 1], &options, None).unwrap_err();
    assert_eq!(
        err,
        AssociationError::ExtraBlobs {
            screen: 2,
            view: 0,
            blobs: 3,
            extra: 1
        }
    );
}

// ---------------------------------------------------------------------------------------------
// 4. Blob and camera counts
// ---------------------------------------------------------------------------------------------

/// Points spread over screen `screen`, away from the nominal frame's spots.
fn strays(screen: usize, n: usize) -> Vec<Vector3<f64>> {
    let x = if screen == 0 {
        -rig::SCREEN_X
    } else {
        rig::SCREEN_X
    };
    (0..n)
        .map(|i| {
            let t = i as f64 / n as f64;
            Vector3::new(
                x,
                -2500.0 + 5000.0 * t,
                if i % 2 == 0 { 800.0 } else { 5200.0 },
            )
        })
        .collect()
}

#[test]
fn too_many_blobs_in_one_view() {
    let options = AssociationOptions::default();
    for screen in 0..2 {
        for view in 0..2 {
            // Two spots and six strays: the limit, still considered (and then set aside).
            let mut scene = nominal();
            for p in strays(screen, MAX_VIEW_SPOTS - 2) {
                scene.add_blob(screen, view, &p);
            }
            let frame = scene.associate(&options, None).unwrap();
            assert_eq!(
                usize::from(frame.stray_blobs[screen]),
                MAX_VIEW_SPOTS - 2,
                "screen {}, camera {view}",
                screen + 1
            );
            // One more is refused before any triangulation.
            let mut scene = nominal();
            for p in strays(screen, MAX_VIEW_SPOTS - 1) {
                scene.add_blob(screen, view, &p);
            }
            assert_eq!(
                scene.associate(&options, None).unwrap_err(),
                AssociationError::TooManyBlobs {
                    screen: screen as u8 + 1,
                    view,
                    spots: 9,
                    max: MAX_VIEW_SPOTS
                }
            );
        }
    }
}

#[test]
fn a_screen_needs_one_or_two_cameras() {
    let options = AssociationOptions::default();
    let scene = nominal();
    let c = &scene.cameras;
    let view = |s: usize, k: usize| View {
        camera: &c[s][k],
        spots: &scene.blobs[s][k],
    };
    let two = [[view(0, 0), view(0, 1)], [view(1, 0), view(1, 1)]];
    let three = [
        [view(0, 0), view(0, 1), view(0, 0)],
        [view(1, 0), view(1, 1), view(1, 0)],
    ];
    let none: [View<'_>; 0] = [];
    for screen in 0..2 {
        for (views, n) in [(&none[..], 0), (&three[screen][..], 3)] {
            let mut screens = [0, 1].map(|s| ScreenViews {
                screen: screen_geometry(s),
                views: &two[s],
            });
            screens[screen].views = views;
            assert_eq!(
                associate_frame(&screens, &options, None).unwrap_err(),
                AssociationError::ViewCount {
                    screen: screen as u8 + 1,
                    views: n
                }
            );
        }
    }
    let screens = [0, 1].map(|s| ScreenViews {
        screen: screen_geometry(s),
        views: &two[s],
    });
    assert!(associate_frame(&screens, &options, None).is_ok());
}

// ---------------------------------------------------------------------------------------------
// 5. Beam angles
// ---------------------------------------------------------------------------------------------

#[test]
fn wrong_beam_angles_fit_no_join() {
    let scene = nominal();
    let mut options = AssociationOptions::default();
    options.attitude.geometry = BeamGeometry::new(15.0 * DEG, -15.0 * DEG).unwrap();
    match scene.associate(&options, None).unwrap_err() {
        AssociationError::NoBeamFit { chi2, limit } => {
            assert_eq!(limit, options.attitude.max_chi2);
            assert!(chi2.iter().all(|&c| c > limit), "{chi2:?}");
        }
        e => panic!("expected NoBeamFit, got {e:?}"),
    }
    // The same frame with the right angles associates, the wrong join far off.
    let frame = scene
        .associate(&AssociationOptions::default(), None)
        .unwrap();
    assert!(frame.pose.attitude.chi2 < 1e-9);
    assert!(frame.rejected_join_chi2 > 1e3);
}

#[test]
fn accepting_any_chi2_makes_the_joins_ambiguous() {
    // With no chi-square limit both joins "fit": association must then refuse rather than
    // pick one.
    let scene = nominal();
    let mut options = AssociationOptions::default();
    options.attitude.max_chi2 = f64::INFINITY;
    match scene.associate(&options, None) {
        Err(AssociationError::AmbiguousBeams { chi2 }) => {
            assert!(chi2.iter().all(|c| c.is_finite()), "{chi2:?}");
        }
        other => panic!("expected AmbiguousBeams, got {other:?}"),
    }
}

// ---------------------------------------------------------------------------------------------
// 6. Labels
// ---------------------------------------------------------------------------------------------

/// `b` with beams A and B swapped: the half turn about the beams' bisector in the body.
fn flipped(b: &Matrix3<f64>) -> Matrix3<f64> {
    let g = BeamGeometry::paper();
    let m = 0.5 * (g.alpha + g.beta);
    let u = Vector3::new(m.cos(), m.sin(), 0.0);
    (u * u.transpose() * 2.0 - Matrix3::identity()) * b
}

#[test]
fn labels_undecided_by_upright_follow_the_previous_frame() {
    // Roll 80 deg puts the beams within 10 deg of vertical: their spots land 20 m up the
    // screens. The upright rule is instead made to abstain by asking for |z_d . z_w| >= 0.99.
    let angles = [10.0 * DEG, -8.0 * DEG, 12.0 * DEG];
    let b = euler_to_matrix(angles[0], angles[1], angles[2]);
    let z_up = b[(2, 2)];
    assert!(z_up > 0.9 && z_up < 0.99, "{z_up}");
    let scene = nominal();
    let options = AssociationOptions {
        min_upright: 0.99,
        ..AssociationOptions::default()
    };
    match scene.associate(&options, None).unwrap_err() {
        AssociationError::AmbiguousLabels { z_up: got, min } => {
            assert!((got - z_up).abs() < 1e-9, "{got} vs {z_up}");
            assert_eq!(min, 0.99);
        }
        e => panic!("expected AmbiguousLabels, got {e:?}"),
    }

    // Previous frame: the truth, slightly off (a previous frame is never exactly this one).
    let near_truth = euler_to_matrix(angles[0] + 2.0 * DEG, angles[1] - 3.0 * DEG, angles[2]);
    for previous in [b, near_truth] {
        let frame = scene.associate(&options, Some(&previous)).unwrap();
        assert_eq!(frame.labelling, Labelling::Continuity);
        scene.check_labels(&frame, Some(1e-6), "previous = truth");
        assert!((frame.pose.attitude.matrix - b).amax() < 1e-8);
    }

    // Previous frame: the flipped attitude. Continuity then picks the other labelling, A for B.
    let flip = flipped(&b);
    assert!(flip[(2, 2)] < -0.9, "the flip turns z_d down");
    let frame = scene.associate(&options, Some(&flip)).unwrap();
    assert_eq!(frame.labelling, Labelling::Continuity);
    assert!((frame.pose.attitude.matrix - flip).amax() < 1e-8);
    for (k, other) in [(0, 2), (1, 3), (2, 0), (3, 1)] {
        let err = (frame.spots.spots[k] - scene.truth[other]).norm();
        assert!(
            err < 1e-6,
            "spot {k} should be true spot {other} ({err} mm)"
        );
        assert_eq!(
            frame.sources[k].screen, frame.sources[other].screen,
            "swapping beams keeps the screens"
        );
    }

    // With the default threshold the upright rule decides, whatever the previous frame says.
    let options = AssociationOptions::default();
    for previous in [None, Some(&b), Some(&flip)] {
        let frame = scene.associate(&options, previous).unwrap();
        assert_eq!(frame.labelling, Labelling::Upright);
        scene.check_labels(&frame, Some(1e-6), "upright");
    }
}

// ---------------------------------------------------------------------------------------------
// 8. Options
// ---------------------------------------------------------------------------------------------

#[test]
fn invalid_options_name_the_field() {
    let scene = nominal();
    let base = AssociationOptions::default();
    let cases: [(&str, AssociationOptions); 12] = [
        (
            "max_stereo_chi2",
            AssociationOptions {
                max_stereo_chi2: 0.0,
                ..base
            },
        ),
        (
            "max_stereo_chi2",
            AssociationOptions {
                max_stereo_chi2: f64::NAN,
                ..base
            },
        ),
        (
            "max_plane_distance_mm",
            AssociationOptions {
                max_plane_distance_mm: -1.0,
                ..base
            },
        ),
        (
            "edge_margin_mm",
            AssociationOptions {
                edge_margin_mm: -0.5,
                ..base
            },
        ),
        (
            "edge_margin_mm",
            AssociationOptions {
                edge_margin_mm: f64::NAN,
                ..base
            },
        ),
        (
            "flatness_mm",
            AssociationOptions {
                flatness_mm: 0.0,
                ..base
            },
        ),
        (
            "flatness_mm",
            AssociationOptions {
                flatness_mm: f64::INFINITY,
                ..base
            },
        ),
        (
            "min_upright",
            AssociationOptions {
                min_upright: 0.0,
                ..base
            },
        ),
        (
            "min_upright",
            AssociationOptions {
                min_upright: 1.0,
                ..base
            },
        ),
        (
            "min_upright",
            AssociationOptions {
                min_upright: f64::NAN,
                ..base
            },
        ),
        (
            "sigma_px",
            AssociationOptions {
                triangulation: TriangulationOptions {
                    sigma_px: -0.1,
                    ..base.triangulation
                },
                ..base
            },
        ),
        (
            "max_iterations",
            AssociationOptions {
                triangulation: TriangulationOptions {
                    max_iterations: 0,
                    ..base.triangulation
                },
                ..base
            },
        ),
    ];
    for (field, options) in cases {
        for result in [
            options.validate().map(|_| ()),
            scene.associate(&options, None).map(|_| ()),
        ] {
            match result {
                Err(AssociationError::InvalidOption { field: got, reason }) => {
                    assert_eq!(got, field);
                    assert!(!reason.is_empty());
                }
                other => panic!("{field}: expected InvalidOption, got {other:?}"),
            }
        }
    }
    // The attitude's options are checked too, and reported as the attitude's.
    let mut options = base;
    options.attitude.max_iterations = 0;
    assert_eq!(
        scene.associate(&options, None).unwrap_err(),
        AssociationError::Attitude(AttitudeError::InvalidOption {
            field: "max_iterations",
            reason: "must be at least 1"
        })
    );
    assert!(base.validate().is_ok());
}
