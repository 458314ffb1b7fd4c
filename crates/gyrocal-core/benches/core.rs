//! Criterion benchmarks of the core's hot paths, run on demand with `cargo bench -p gyrocal-core`
//! (never in CI): projection, Tsai calibration on 300 points, triangulation per spot, attitude
//! per frame, spot detection per megabyte of image and gyro calibration per gyro sample.
//!
//! Every input is synthetic and seeded, so two runs time the same work. The comparisons with
//! other tools are in `bench/compare` (see `docs/benchmarks.md`).

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use gyrocal_core::attitude::{
    AttitudeOptions, BeamGeometry, SpotFrame, estimate_attitude, estimate_pose, euler_to_matrix,
    screen_spots,
};
use gyrocal_core::calibration::{CalibrationOptions, calibrate_tsai};
use gyrocal_core::camera::Camera;
use gyrocal_core::gyro::{AttitudeSample, GyroFitOptions, GyroModel, GyroSample, calibrate_gyro};
use gyrocal_core::rotation::exp_so3;
use gyrocal_core::spot::{
    DetectOptions, ImageView, NoiseDraw, Run, SensorModel, SimSpot, Spot, detect_spots,
    render_spots,
};
use gyrocal_core::triangulation::{
    Observation, TriangulationOptions, triangulate_batch, triangulate_linear,
    triangulate_linear_batch, triangulate_optimal,
};
use gyrocal_test_support::gyro::{attitude as motion, rate as body_rate, tactical};
use gyrocal_test_support::star_i;
use nalgebra::{Matrix3, Vector2, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal, Poisson, StandardNormal};

const DEG: f64 = std::f64::consts::PI / 180.0;

/// World-to-camera rotation of a camera at `eye` looking at `target`, image y down.
fn look_at(eye: &Vector3<f64>, target: &Vector3<f64>, up: &Vector3<f64>) -> Matrix3<f64> {
    let z = (target - eye).normalize();
    let x = z.cross(up).normalize();
    let y = z.cross(&x);
    Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()])
}

/// A camera 1 m from `target` in direction `dir`, seeing +-100 mm over most of its image.
fn camera(dir: Vector3<f64>, target: Vector3<f64>, kappa1: f64) -> Camera {
    let eye = target + dir.normalize() * 1000.0;
    let rotation = look_at(&eye, &target, &Vector3::new(0.0, 0.0, 1.0));
    Camera {
        sensor: star_i(),
        f: 1000.0 * 220.0 * 0.023 / 200.0,
        kappa1,
        cx: 291.3,
        cy: 187.6,
        sx: 1.002,
        rotation,
        translation: -(rotation * eye),
    }
}

fn projection(c: &mut Criterion) {
    let cam = camera(Vector3::new(0.3, -1.0, 0.4), Vector3::zeros(), -5e-4);
    let mut rng = StdRng::seed_from_u64(1);
    let points: Vec<Vector3<f64>> = (0..1000)
        .map(|_| Vector3::from_fn(|_, _| rng.random_range(-80.0..80.0)))
        .collect();
    let mut g = c.benchmark_group("projection");
    g.throughput(Throughput::Elements(points.len() as u64));
    g.bench_function("project_1000_points", |b| {
        b.iter(|| {
            let mut sum = Vector2::zeros();
            for p in &points {
                sum += black_box(&cam).project(black_box(p)).unwrap();
            }
            sum
        })
    });
    g.finish();
}

fn calibration(c: &mut Criterion) {
    // Willson-like target: three 10 x 10 grids of 20 mm pitch 20 mm apart (300 points), seen
    // obliquely, with 0.1 px of noise on the pixels.
    let cam = camera(
        Vector3::new(0.4, -0.3, 1.0),
        Vector3::new(90.0, 90.0, 20.0),
        -5e-4,
    );
    let mut rng = StdRng::seed_from_u64(2);
    let noise = Normal::new(0.0, 0.1).unwrap();
    let mut world = Vec::new();
    let mut image = Vec::new();
    for z in [0.0, 20.0, 40.0] {
        for i in 0..10 {
            for j in 0..10 {
                let w = Vector3::new(20.0 * f64::from(i), 20.0 * f64::from(j), z);
                let p = cam.project(&w).unwrap();
                world.push([w.x, w.y, w.z]);
                image.push([p.x + noise.sample(&mut rng), p.y + noise.sample(&mut rng)]);
            }
        }
    }
    let options = CalibrationOptions::default();
    let sensor = star_i();
    let mut g = c.benchmark_group("calibration");
    g.sample_size(30);
    g.bench_function("tsai_300_points", |b| {
        b.iter(|| calibrate_tsai(black_box(&world), black_box(&image), &sensor, &options).unwrap())
    });
    g.finish();
}

fn triangulation(c: &mut Criterion) {
    let target = Vector3::new(0.0, 0.0, 0.0);
    let left = camera(Vector3::new(-0.35, -1.0, 0.15), target, -4e-4);
    let right = camera(Vector3::new(0.4, -1.0, 0.1), target, -6e-4);
    let mut rng = StdRng::seed_from_u64(3);
    let noise = Normal::new(0.0, 0.1).unwrap();
    let pixels: Vec<[Vector2<f64>; 2]> = (0..1000)
        .map(|_| {
            let p = Vector3::from_fn(|_, _| rng.random_range(-60.0..60.0));
            [&left, &right].map(|cam| {
                cam.project(&p).unwrap()
                    + Vector2::new(noise.sample(&mut rng), noise.sample(&mut rng))
            })
        })
        .collect();
    let options = TriangulationOptions::default();
    // Gauss-Newton iterations per spot, which the time per spot is proportional to.
    let iterations: u32 = pixels
        .iter()
        .map(|[a, bb]| {
            let obs = [Observation::new(&left, *a), Observation::new(&right, *bb)];
            triangulate_optimal(&obs, &options).unwrap().iterations
        })
        .sum();
    eprintln!(
        "triangulation: {:.2} Gauss-Newton iterations per spot",
        f64::from(iterations) / pixels.len() as f64
    );
    let mut g = c.benchmark_group("triangulation");
    g.throughput(Throughput::Elements(pixels.len() as u64));
    g.bench_function("optimal_per_spot", |b| {
        b.iter(|| {
            let mut sum = Vector3::zeros();
            for [a, bb] in &pixels {
                let obs = [Observation::new(&left, *a), Observation::new(&right, *bb)];
                sum += triangulate_optimal(black_box(&obs), &options)
                    .unwrap()
                    .point;
            }
            sum
        })
    });
    g.bench_function("linear_per_spot", |b| {
        b.iter(|| {
            let mut sum = Vector3::zeros();
            for [a, bb] in &pixels {
                let obs = [Observation::new(&left, *a), Observation::new(&right, *bb)];
                sum += triangulate_linear(black_box(&obs)).unwrap();
            }
            sum
        })
    });
    // The same spots through the batch (cameras gathered once), as `gyrocal.triangulate`
    // calls it; and the optimal batch.
    let flat: Vec<[f64; 2]> = pixels.iter().flatten().map(|p| [p.x, p.y]).collect();
    let cams = [left, right];
    let mut points = vec![[0.0; 3]; pixels.len()];
    let mut covariances = vec![[[0.0; 3]; 3]; pixels.len()];
    g.bench_function("linear_batch_per_spot", |b| {
        b.iter(|| {
            triangulate_linear_batch(&cams, black_box(&flat), &options, &mut points, None)
                .unwrap()
                .solved
        })
    });
    g.bench_function("optimal_batch_per_spot", |b| {
        b.iter(|| {
            triangulate_batch(
                &cams,
                black_box(&flat),
                None,
                &options,
                &mut points,
                &mut covariances,
                None,
            )
            .unwrap()
            .solved
        })
    });
    g.finish();
}

fn attitude(c: &mut Criterion) {
    // Frames of the paper's rig (screens 7 m apart) over its range of angles, with 0.1 mm of
    // noise on every spot coordinate.
    let geometry = BeamGeometry::paper();
    let mut rng = StdRng::seed_from_u64(4);
    let noise = Normal::new(0.0, 0.1).unwrap();
    let frames: Vec<SpotFrame> = (0..200)
        .map(|_| {
            let b = euler_to_matrix(
                rng.random_range(-40.0..40.0) * DEG,
                rng.random_range(-25.0..25.0) * DEG,
                rng.random_range(-35.0..35.0) * DEG,
            );
            let origin = Vector3::from_fn(|_, _| rng.random_range(-40.0..40.0));
            let mut spots = screen_spots(&b, &origin, 50.0, &geometry, 3500.0).unwrap();
            for s in &mut spots {
                *s += Vector3::from_fn(|_, _| noise.sample(&mut rng));
            }
            SpotFrame::isotropic(spots, 0.1)
        })
        .collect();
    let options = AttitudeOptions::default();
    let mut g = c.benchmark_group("attitude");
    g.throughput(Throughput::Elements(frames.len() as u64));
    g.bench_function("optimal_per_frame", |b| {
        b.iter(|| {
            let mut sum = 0.0;
            for f in &frames {
                sum += estimate_attitude(black_box(f), &options).unwrap().yaw;
            }
            sum
        })
    });
    g.bench_function("pose_per_frame", |b| {
        b.iter(|| {
            let mut sum = 0.0;
            for f in &frames {
                sum += estimate_pose(black_box(f), &options)
                    .unwrap()
                    .position
                    .origin
                    .x;
            }
            sum
        })
    });
    g.finish();
}

fn spot_detection(c: &mut Criterion) {
    // A 2048 x 2048 16-bit frame (8 MiB) with four spots, as one camera of the rig sees them.
    let (w, h) = (2048, 2048);
    let sensor = SensorModel {
        gain_e_per_dn: 2.0,
        read_noise_e: 5.0,
        background_e: 100.0,
        black_level_dn: 200.0,
        full_scale_dn: u16::MAX,
    };
    let e = sensor.electrons_for_peak_snr(2.0, 2.0, 100.0);
    let spots = [
        SimSpot::round(300.4, 500.7, 2.0, e),
        SimSpot::round(1500.2, 480.1, 2.5, e),
        SimSpot::round(420.8, 1600.3, 2.0, e),
        SimSpot::round(1700.6, 1650.9, 1.5, e),
    ];
    let mut rng = StdRng::seed_from_u64(5);
    let mut noise = |d: NoiseDraw| match d {
        NoiseDraw::Poisson(m) if m > 0.0 => Poisson::new(m).unwrap().sample(&mut rng),
        NoiseDraw::Poisson(_) => 0.0,
        NoiseDraw::StandardNormal => rng.sample(StandardNormal),
    };
    let mut buf = vec![0u16; w * h];
    render_spots(&mut buf, w, h, w, &spots, &sensor, &mut noise).unwrap();
    let image = ImageView::new_u16(&buf, w, h, w).unwrap();
    let mut runs = vec![Run::EMPTY; 4096];
    let mut out = [Spot::EMPTY; 16];
    let mut g = c.benchmark_group("spot_detection");
    g.throughput(Throughput::Bytes((w * h * 2) as u64));
    for (name, options) in [
        ("default_per_byte", DetectOptions::default()),
        (
            "gain_given_per_byte",
            DetectOptions {
                gain_e_per_dn: Some(sensor.gain_e_per_dn),
                ..DetectOptions::default()
            },
        ),
    ] {
        g.bench_function(name, |b| {
            b.iter(|| {
                let d = detect_spots(black_box(&image), &options, &mut runs, &mut out, &mut [])
                    .unwrap();
                assert_eq!(d.spots_found, 4);
                d
            })
        });
    }
    g.finish();
}

fn gyro_calibration(c: &mut Criterion) {
    // 60 s of a 1 kHz tactical-grade gyro against a 200 Hz attitude with 5 arcsec of noise.
    let (seconds, att_hz, gyro_hz): (f64, f64, f64) = (60.0, 200.0, 1000.0);
    // The tests' tactical gyro with a g-sensitivity of 0.5 deg/h/g on each axis.
    let truth = GyroModel {
        g_sensitivity: Matrix3::identity() * (0.5 * DEG / 3600.0 / 9.80665),
        ..tactical()
    };
    let mut rng = StdRng::seed_from_u64(6);
    let n01 = Normal::new(0.0, 1.0).unwrap();
    let sigma = 5.0 / 3600.0 * DEG;
    let att: Vec<AttitudeSample> = (0..(seconds * att_hz) as usize)
        .map(|j| {
            let t = j as f64 / att_hz;
            let e = Vector3::from_fn(|_, _| sigma * n01.sample(&mut rng));
            AttitudeSample {
                t_s: t,
                matrix: exp_so3(&(-e)) * motion(t),
                covariance: Matrix3::identity() * (sigma * sigma),
            }
        })
        .collect();
    let sd = 0.05 * DEG / 60.0 * gyro_hz.sqrt();
    let gyro: Vec<GyroSample> = (0..((seconds + 0.4) * gyro_hz) as usize)
        .map(|k| {
            let tg = -0.2 + k as f64 / gyro_hz;
            let tc = tg + truth.time_offset_s;
            let f = motion(tc) * Vector3::new(0.0, 0.0, 9.80665);
            GyroSample {
                t_s: tg,
                raw: truth.output(&body_rate(tc), &f)
                    + Vector3::from_fn(|_, _| sd * n01.sample(&mut rng)),
                invalid: false,
            }
        })
        .collect();
    let options = GyroFitOptions::default();
    let mut g = c.benchmark_group("gyro_calibration");
    g.sample_size(10);
    g.throughput(Throughput::Elements(gyro.len() as u64));
    g.bench_function("fit_per_gyro_sample", |b| {
        b.iter(|| calibrate_gyro(black_box(&att), black_box(&gyro), &options).unwrap())
    });
    g.finish();
}

criterion_group!(
    benches,
    projection,
    calibration,
    triangulation,
    attitude,
    spot_detection,
    gyro_calibration
);
criterion_main!(benches);
