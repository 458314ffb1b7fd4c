//! The core's result and option types go to JSON and back unchanged (every float to the bit:
//! serde_json's `float_roundtrip`), with their fields named as in Rust.

mod common;
#[path = "rig/mod.rs"]
mod rig;

use common::{grid_target, project_all, random_camera};
use gyrocal_core::attitude::{
    AttitudeEstimate, AttitudeOptions, BeamGeometry, Method, Pose, SpotFrame, estimate_pose,
    screen_spots,
};
use gyrocal_core::calibration::{CalibrationOptions, TsaiCalibration, calibrate_tsai};
use gyrocal_core::gyro::{
    AttitudeSample, GyroFit, GyroFitOptions, GyroModel, GyroSample, calibrate_gyro,
};
use gyrocal_core::rotation::{EulerConvention, euler_to_matrix};
use gyrocal_core::spot::DetectOptions;
use gyrocal_core::triangulation::{
    Observation, Triangulated, TriangulationOptions, triangulate_optimal,
};
use gyrocal_core::uncertainty::StudyConfig;
use nalgebra::{Matrix3, Vector2, Vector3};
use rand::SeedableRng;
use rand::rngs::StdRng;
use serde::Serialize;
use serde::de::DeserializeOwned;

/// `v` through JSON: equal after, and the JSON again the same text.
fn round_trip<T: Serialize + DeserializeOwned + PartialEq + std::fmt::Debug>(v: &T) -> String {
    let json = serde_json::to_string(v).unwrap();
    let back: T = serde_json::from_str(&json).unwrap_or_else(|e| panic!("{e} reading back {json}"));
    assert_eq!(&back, v, "{json}");
    assert_eq!(serde_json::to_string(&back).unwrap(), json);
    json
}

#[test]
fn options_round_trip() {
    round_trip(&CalibrationOptions::default());
    round_trip(&AttitudeOptions::default());
    round_trip(&AttitudeOptions {
        method: Method::Paper,
        ..AttitudeOptions::default()
    });
    round_trip(&BeamGeometry::paper());
    round_trip(&EulerConvention::AerospaceZyx);
    round_trip(&TriangulationOptions::default());
    round_trip(&GyroFitOptions::default());
    round_trip(&DetectOptions::default());
    round_trip(&StudyConfig::default());
}

#[test]
fn a_calibration_round_trips() {
    let mut rng = StdRng::seed_from_u64(3);
    let origin = Vector3::new(50.0, 80.0, 0.0);
    let world = grid_target(&[0.0, 20.0, 40.0], &origin);
    let truth = random_camera(
        &mut rng,
        &(Vector3::new(100.0, 100.0, 20.0) - origin),
        false,
    );
    let image = project_all(&truth, &world);
    let cal: TsaiCalibration = calibrate_tsai(
        &world,
        &image,
        &truth.sensor,
        &CalibrationOptions::default(),
    )
    .unwrap();
    let json = round_trip(&cal);
    assert!(json.contains("\"camera\""), "{json}");
}

#[test]
fn an_attitude_and_a_triangulation_round_trip() {
    let b = euler_to_matrix(0.2, -0.1, 0.3);
    let spots = screen_spots(
        &b,
        &Vector3::new(12.0, -30.0, 1500.0),
        80.0,
        &BeamGeometry::paper(),
        3500.0,
    )
    .unwrap();
    let frame = SpotFrame::isotropic(spots, 0.1);
    round_trip(&frame);
    let pose: Pose = estimate_pose(&frame, &AttitudeOptions::default()).unwrap();
    round_trip(&pose);
    let att: AttitudeEstimate = pose.attitude;
    let json = round_trip(&att);
    assert!(json.contains("\"matrix\""), "{json}");

    let cams = rig::cameras_for_screen2();
    let p = Vector3::new(3500.0, 300.0, 2500.0);
    let px: Vec<Vector2<f64>> = cams.iter().map(|c| c.project(&p).unwrap()).collect();
    let obs: Vec<Observation<'_>> = cams
        .iter()
        .zip(&px)
        .map(|(c, x)| Observation::new(c, *x))
        .collect();
    let t: Triangulated = triangulate_optimal(&obs, &TriangulationOptions::default()).unwrap();
    round_trip(&t);
}

/// Smooth motion over the paper's ranges: world-to-body matrix at time `t` (s).
fn attitude(t: f64) -> Matrix3<f64> {
    let w = 2.0 * std::f64::consts::PI;
    let d = std::f64::consts::PI / 180.0;
    euler_to_matrix(
        30.0 * d * (w * 0.11 * t).sin() + 12.0 * d * (w * 0.37 * t + 1.0).sin(),
        20.0 * d * (w * 0.13 * t + 0.5).sin() + 8.0 * d * (w * 0.41 * t).sin(),
        25.0 * d * (w * 0.07 * t + 2.0).sin() + 10.0 * d * (w * 0.29 * t + 0.3).sin(),
    )
}

#[test]
fn a_gyro_fit_round_trips() {
    // Noise-free: the gyro reads the body rate `[w x] = -dB/dt B^T` plus a bias.
    let truth = GyroModel {
        bias: Vector3::new(1e-5, 0.0, -2e-5),
        ..GyroModel::IDEAL
    };
    let att: Vec<AttitudeSample> = (0..3000)
        .map(|j| {
            let t = j as f64 * 0.01;
            AttitudeSample {
                t_s: t,
                matrix: attitude(t),
                covariance: Matrix3::identity() * 1e-10,
            }
        })
        .collect();
    let gyro: Vec<GyroSample> = (0..(4 * att.len() + 8))
        .map(|k| {
            let t = k as f64 * 0.0025 - 0.01;
            let e = 1e-5;
            let m = -(attitude(t + e) - attitude(t - e)) / (2.0 * e) * attitude(t).transpose();
            let rate = Vector3::new(m[(2, 1)], m[(0, 2)], m[(1, 0)]);
            let f = attitude(t) * Vector3::new(0.0, 0.0, 9.80665);
            GyroSample {
                t_s: t,
                raw: truth.output_at(t, &rate, &f),
                invalid: false,
            }
        })
        .collect();
    round_trip(&att[7]);
    round_trip(&gyro[7]);
    round_trip(&truth);
    let options = GyroFitOptions {
        rate_noise_psd: Some(1e-12),
        ..GyroFitOptions::default()
    };
    let fit: GyroFit = calibrate_gyro(&att, &gyro, &options).unwrap();
    let json = round_trip(&fit);
    for field in ["\"model\"", "\"covariance\"", "\"chi2\"", "\"linearity\""] {
        assert!(json.contains(field), "{field} in {json}");
    }
}
