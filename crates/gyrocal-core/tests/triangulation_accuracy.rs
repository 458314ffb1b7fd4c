//! Triangulation on the paper's rig: exact recovery of noise-free spots, the linear method's
//! equations against the paper's eq. (31)-(33), the optimal method against the linear one under
//! noise, and the batch API.

#[path = "rig/mod.rs"]
mod rig;

use gyrocal_core::Camera;
use gyrocal_core::triangulation::{
    LinearWeighting, Observation, TriangulationError, TriangulationOptions, linear_equations,
    triangulate_batch, triangulate_batch_vec, triangulate_linear, triangulate_linear_with,
    triangulate_optimal,
};
use nalgebra::{DMatrix, DVector, Matrix2, Vector2, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;
use rig::{cameras_for_screen1, cameras_for_screen2, pixel, screen_grid, screen1, screen2};

fn observations<'a>(cams: &'a [Camera], p: &Vector3<f64>) -> Vec<Observation<'a>> {
    cams.iter()
        .map(|c| Observation::new(c, pixel(c, p)))
        .collect()
}

#[test]
fn the_rig_cameras_see_their_whole_screen() {
    for (cams, x) in [
        (cameras_for_screen2(), rig::SCREEN_X),
        (cameras_for_screen1(), -rig::SCREEN_X),
    ] {
        for cam in &cams {
            // Camera z points across the room; image "up" is world up.
            assert!(cam.rotation.row(2)[0].signum() == x.signum());
            assert!(cam.rotation.row(1)[2] < 0.0);
            let c = cam.centre_in_world();
            assert!((c.x.abs() - 3300.0).abs() < 1e-9);
        }
        let mut worst_margin = f64::INFINITY;
        for p in screen_grid(x, 15, 13, 1.0) {
            for cam in &cams {
                assert!(rig::visible(cam, &p, 20.0), "{p:?} not visible");
                let px = pixel(cam, &p);
                worst_margin = worst_margin
                    .min(px.x)
                    .min(px.y)
                    .min(1279.0 - px.x)
                    .min(1023.0 - px.y);
            }
        }
        eprintln!("screen x = {x}: smallest margin to the image border {worst_margin:.1} px");
    }
}

#[test]
fn noise_free_spots_are_recovered_to_1e_9_mm_by_every_method() {
    let mut worst = [0.0f64; 5];
    let mut count = 0;
    for (cams, x, plane) in [
        (cameras_for_screen2(), rig::SCREEN_X, screen2()),
        (cameras_for_screen1(), -rig::SCREEN_X, screen1()),
    ] {
        let free = TriangulationOptions::default();
        let on_plane = TriangulationOptions {
            plane: Some(plane),
            ..free
        };
        let paper = TriangulationOptions {
            linear_weighting: LinearWeighting::Paper,
            ..free
        };
        // The whole screen, and points in the room in front of it (not on any plane).
        let mut spots = screen_grid(x, 15, 13, 1.0);
        let mut rng = StdRng::seed_from_u64(31);
        while spots.len() < 195 + 100 {
            let p = Vector3::new(
                x * rng.random_range(0.2..1.0),
                rng.random_range(-3000.0..3000.0),
                rng.random_range(500.0..5500.0),
            );
            if cams.iter().all(|c| rig::visible(c, &p, 0.0)) {
                spots.push(p);
            }
        }
        for (k, p) in spots.iter().enumerate() {
            let obs = observations(&cams, p);
            let on_screen = k < 195;
            let results = [
                Some(triangulate_linear(&obs).unwrap()),
                Some(triangulate_linear_with(&obs, &paper).unwrap()),
                Some(triangulate_optimal(&obs, &free).unwrap().point),
                on_screen.then(|| triangulate_optimal(&obs, &on_plane).unwrap().point),
                on_screen.then(|| triangulate_optimal(&obs[..1], &on_plane).unwrap().point),
            ];
            for (w, r) in worst.iter_mut().zip(results) {
                if let Some(q) = r {
                    *w = w.max((q - p).norm());
                }
            }
            count += 1;
        }
    }
    eprintln!(
        "{count} spots; worst error (mm): linear {:.1e}, paper rows {:.1e}, optimal {:.1e}, \
         on plane {:.1e}, one camera on plane {:.1e}",
        worst[0], worst[1], worst[2], worst[3], worst[4]
    );
    for w in worst {
        assert!(w < 1e-9, "{worst:?}");
    }
}

#[test]
fn more_than_two_cameras() {
    let [a, b] = cameras_for_screen2();
    let c = rig::camera(
        Vector3::new(-3300.0, 0.0, 5500.0),
        Vector3::new(3500.0, 0.0, 2500.0),
        16.0,
        -3e-4,
        (640.0, 512.0),
        1.0,
    );
    let cams = [a, b, c];
    let p = Vector3::new(3500.0, -800.0, 2800.0);
    let obs = observations(&cams, &p);
    assert!((triangulate_linear(&obs).unwrap() - p).norm() < 1e-9);
    let t = triangulate_optimal(&obs, &TriangulationOptions::default()).unwrap();
    assert!((t.point - p).norm() < 1e-9);
    // A third camera only adds information.
    let two = triangulate_optimal(&obs[..2], &TriangulationOptions::default()).unwrap();
    for k in 0..3 {
        assert!(t.covariance[(k, k)] < two.covariance[(k, k)]);
    }
}

/// The linear method solves exactly the paper's system: the stacked eq. (31)-(32) rows
/// `A x + b = 0` (eq. 33) solved by least squares, independent of this crate's solver.
#[test]
fn linear_method_is_the_papers_least_squares() {
    let cams = cameras_for_screen2();
    let mut rng = StdRng::seed_from_u64(7);
    let paper = TriangulationOptions {
        linear_weighting: LinearWeighting::Paper,
        ..Default::default()
    };
    let mut unit_vs_paper: f64 = 0.0;
    for p in screen_grid(rig::SCREEN_X, 5, 4, 0.9) {
        let obs: Vec<Observation> = cams
            .iter()
            .map(|c| {
                let noise = Vector2::new(rng.sample(StandardNormal), rng.sample(StandardNormal));
                Observation::new(c, pixel(c, &p) + noise * 0.5)
            })
            .collect();
        let mut a = DMatrix::zeros(4, 3);
        let mut b = DVector::zeros(4);
        let mut an = DMatrix::zeros(4, 3);
        let mut bn = DVector::zeros(4);
        for (i, o) in obs.iter().enumerate() {
            let rows = linear_equations(o).unwrap();
            // Each row is (Xu r3 - f r_k) . P + (Xu Tz - f T_k), with (Xu, Yu) the ideal point.
            let u = o.camera.undistort_pixel(&o.pixel);
            let r = o.camera.rotation;
            let norm0 = (u.x * u.x + o.camera.f * o.camera.f).sqrt();
            let got = Vector3::new(rows[0][0], rows[0][1], rows[0][2]);
            let want: Vector3<f64> = r.row(2).transpose() * u.x - r.row(0).transpose() * o.camera.f;
            assert!((got - want).norm() < 1e-12 && (got.norm() - norm0).abs() < 1e-12);
            for k in 0..2 {
                let len = (rows[k][0].powi(2) + rows[k][1].powi(2) + rows[k][2].powi(2)).sqrt();
                for j in 0..3 {
                    a[(2 * i + k, j)] = rows[k][j];
                    an[(2 * i + k, j)] = rows[k][j] / len;
                }
                b[2 * i + k] = rows[k][3];
                bn[2 * i + k] = rows[k][3] / len;
            }
        }
        // A x + b = 0 by SVD least squares.
        let x_paper = a.clone().svd(true, true).solve(&(-&b), 1e-15).unwrap();
        let x_unit = an.clone().svd(true, true).solve(&(-&bn), 1e-15).unwrap();
        let mine_paper = triangulate_linear_with(&obs, &paper).unwrap();
        let mine_unit = triangulate_linear(&obs).unwrap();
        for k in 0..3 {
            assert!(
                (mine_paper[k] - x_paper[k]).abs() < 1e-7,
                "{mine_paper} {x_paper}"
            );
            assert!(
                (mine_unit[k] - x_unit[k]).abs() < 1e-7,
                "{mine_unit} {x_unit}"
            );
        }
        unit_vs_paper = unit_vs_paper.max((mine_unit - mine_paper).norm());
    }
    // The two weightings differ under noise, though not by much on this rig.
    eprintln!(
        "largest difference between unit-row and paper-row solutions: {unit_vs_paper:.3e} mm"
    );
    assert!(unit_vs_paper > 1e-9 && unit_vs_paper < 1.0);
}

/// Under noise the optimal estimate never has a larger reprojection cost than the linear one,
/// and when the cameras' noise differs (which the linear method cannot weigh) its error is
/// clearly smaller.
#[test]
fn optimal_beats_or_equals_linear_under_noise() {
    let cams = cameras_for_screen2();
    let mut rng = StdRng::seed_from_u64(2024);
    let trials = 3000;
    let spots = screen_grid(rig::SCREEN_X, 6, 5, 0.95);
    // Equal noise (0.2 px): cost never larger, mean squared error no larger.
    let (mut mse_lin, mut mse_opt) = (0.0, 0.0);
    for t in 0..trials {
        let p = spots[t % spots.len()];
        let obs: Vec<Observation> = cams
            .iter()
            .map(|c| {
                let n = Vector2::new(rng.sample(StandardNormal), rng.sample(StandardNormal));
                Observation::new(c, pixel(c, &p) + n * 0.2)
            })
            .collect();
        let opts = TriangulationOptions {
            sigma_px: 0.2,
            ..Default::default()
        };
        let lin = triangulate_linear(&obs).unwrap();
        let opt = triangulate_optimal(&obs, &opts).unwrap();
        let cost = |q: &Vector3<f64>| -> f64 {
            obs.iter()
                .map(|o| (o.camera.project(q).unwrap() - o.pixel).norm_squared())
                .sum()
        };
        assert!(
            cost(&opt.point) <= cost(&lin) * (1.0 + 1e-12) + 1e-20,
            "trial {t}"
        );
        assert!((cost(&opt.point) / 0.04 - opt.chi2).abs() < 1e-9 * (1.0 + opt.chi2));
        mse_lin += (lin - p).norm_squared();
        mse_opt += (opt.point - p).norm_squared();
    }
    let equal = (mse_opt / mse_lin).sqrt();
    // Unequal noise: camera 2's centroids are four times noisier, with covariances stated.
    // Free in space the two views leave one redundant equation, so weighting gains little;
    // on the screen plane (two redundant equations) it gains a lot.
    let sig = [0.1, 0.4];
    let mut ratios = [0.0; 2];
    for (ratio, plane) in ratios.iter_mut().zip([None, Some(screen2())]) {
        let opts = TriangulationOptions {
            plane,
            ..Default::default()
        };
        let (mut mse_lin, mut mse_opt) = (0.0, 0.0);
        for t in 0..trials {
            let p = spots[t % spots.len()];
            let obs: Vec<Observation> = cams
                .iter()
                .zip(sig)
                .map(|(c, s)| {
                    let n = Vector2::new(rng.sample(StandardNormal), rng.sample(StandardNormal));
                    Observation::new(c, pixel(c, &p) + n * s)
                        .with_covariance(Matrix2::identity() * (s * s))
                })
                .collect();
            mse_lin += (triangulate_linear_with(&obs, &opts).unwrap() - p).norm_squared();
            mse_opt += (triangulate_optimal(&obs, &opts).unwrap().point - p).norm_squared();
        }
        *ratio = (mse_opt / mse_lin).sqrt();
    }
    eprintln!(
        "RMS error optimal / linear: equal noise {equal:.4}; camera noise 0.1 / 0.4 px: free \
         {:.4}, on the plane {:.4}",
        ratios[0], ratios[1]
    );
    assert!(equal <= 1.0, "{equal}");
    assert!(ratios[0] < 0.99, "{ratios:?}");
    assert!(ratios[1] < 0.7, "{ratios:?}");
}

#[test]
fn batch_matches_per_spot_and_isolates_failures() {
    let cams = cameras_for_screen1();
    let spots = screen_grid(-rig::SCREEN_X, 7, 6, 0.9);
    let mut rng = StdRng::seed_from_u64(99);
    let mut pixels = Vec::new();
    let mut covs = Vec::new();
    for p in &spots {
        for c in &cams {
            let n = Vector2::new(rng.sample(StandardNormal), rng.sample(StandardNormal));
            let q: Vector2<f64> = pixel(c, p) + n * 0.1;
            pixels.push([q.x, q.y]);
            covs.push([[0.01, 0.002], [0.002, 0.015]]);
        }
    }
    pixels[2 * 5 + 1][0] = f64::NAN; // spot 5 unusable in camera 1
    for plane in [None, Some(screen1())] {
        let opts = TriangulationOptions {
            plane,
            ..Default::default()
        };
        let out = triangulate_batch_vec(&cams, &pixels, Some(&covs), &opts).unwrap();
        assert_eq!(out.summary.spots, spots.len());
        assert_eq!(out.summary.solved, spots.len() - 1);
        assert_eq!(out.summary.failed, 1);
        let want = TriangulationError::NonFinite {
            observation: 1,
            what: "pixel",
        };
        assert_eq!(out.summary.first_failure, Some((5, want)));
        assert_eq!(out.status[5], Err(want));
        assert!(out.points[5].iter().all(|v| v.is_nan()));
        for s in (0..spots.len()).filter(|s| *s != 5) {
            let obs: Vec<Observation> = (0..2)
                .map(|c| {
                    let px = pixels[2 * s + c];
                    let m = covs[2 * s + c];
                    Observation::new(&cams[c], Vector2::new(px[0], px[1]))
                        .with_covariance(Matrix2::new(m[0][0], m[0][1], m[1][0], m[1][1]))
                })
                .collect();
            let one = triangulate_optimal(&obs, &opts).unwrap();
            assert_eq!(out.points[s], [one.point.x, one.point.y, one.point.z]);
            for i in 0..3 {
                for j in 0..3 {
                    assert_eq!(out.covariances[s][i][j], one.covariance[(i, j)]);
                }
            }
            let info = out.status[s].unwrap();
            assert_eq!((info.rms_px, info.iterations), (one.rms_px, one.iterations));
            assert!((Vector3::from(out.points[s]) - spots[s]).norm() < 10.0);
        }
        // The borrowed-slice form without status gives the same numbers.
        let mut points = vec![[0.0; 3]; spots.len()];
        let mut cov = vec![[[0.0; 3]; 3]; spots.len()];
        let summary = triangulate_batch(
            &cams,
            &pixels,
            Some(&covs),
            &opts,
            &mut points,
            &mut cov,
            None,
        )
        .unwrap();
        assert_eq!(summary, out.summary);
        assert_eq!(points[7], out.points[7]);
    }
    // A broken camera is reported before anything is written.
    let mut broken = cams;
    broken[0].rotation[(0, 0)] = 2.0;
    let mut points = vec![[1.0; 3]; spots.len()];
    let mut cov = vec![[[0.0; 3]; 3]; spots.len()];
    let e = triangulate_batch(
        &broken,
        &pixels,
        None,
        &Default::default(),
        &mut points,
        &mut cov,
        None,
    );
    assert!(
        matches!(
            e,
            Err(TriangulationError::InvalidCamera { observation: 0, .. })
        ),
        "{e:?}"
    );
    assert!(points.iter().all(|p| *p == [1.0; 3]));
    assert_eq!(
        triangulate_batch_vec(&cams[..1], &pixels, None, &Default::default()).unwrap_err(),
        TriangulationError::TooFewObservations { got: 1, need: 2 }
    );
}
