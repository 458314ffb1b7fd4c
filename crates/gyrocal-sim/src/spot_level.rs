//! The simulator at the level of the spots: the attitude the pipeline would measure, without
//! rendering or reading a single image.
//!
//! For every frame of a [`SimOptions`] scenario each camera's view of each beam spot is placed
//! at its true pixel plus a Gaussian error with the covariance the image pipeline achieves for
//! that spot, the Cramer-Rao bound of its centroid (`gyrocal_core::spot::centroid_cramer_rao`,
//! which the spot fit attains: `crates/gyrocal-core/tests/spot_precision.rs`), and reported
//! with that covariance; the spots then go through the pipeline's own association and attitude
//! (`gyrocal_core::association`). The gyro stream is the simulator's, sample for sample: the
//! same seed gives the same gyro samples as [`crate::simulate`], and the same motion
//! over the same frames. What the images add beyond this (pixel quantisation, the fit's own
//! small departures from the bound, detection failures) is what the comparison with a
//! rendered run measures (`crates/gyrocal-io/tests/spot_level.rs`). The cameras are the rig's
//! true models: camera calibration errors, which are the same in every frame, are outside
//! this model.
//!
//! A Monte Carlo of the gyro calibration over ten-minute recordings needs tens of thousands of
//! frames per run: rendered, that is minutes per run; at the spot level, seconds.

use crate::geometry::spot_blob;
use crate::{
    GyroOptions, Motion, SimError, SimOptions, checked_true_cameras, gyro_samples, image_spot,
    in_image,
};
use gyrocal_core::association::PixelSpot;
use gyrocal_core::attitude::BeamGeometry;
use gyrocal_core::camera::Camera;
use gyrocal_core::gyro::{AttitudeSample, G2_PRODUCTS, GyroModel, GyroSample};
use gyrocal_core::spot::centroid_cramer_rao;
use gyrocal_io::budget::FrameBlobs;
use gyrocal_io::files::rig::{Rig, ScreenId};
use gyrocal_io::pipeline::{PipelineOptions, RigViews};
use nalgebra::{Matrix2, Matrix3, SMatrix, Vector2, Vector3};
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, StandardNormal};

/// A scenario simulated at the spot level.
#[derive(Debug, Clone)]
pub struct SpotLevelRun {
    /// The measured attitude of every posed frame, time from the first frame (s, camera
    /// clock), with the pipeline's covariance.
    pub attitude: Vec<AttitudeSample>,
    /// The true world-to-body matrix of the same frames.
    pub true_attitude: Vec<Matrix3<f64>>,
    /// The gyro's samples, time from the first frame (s, gyro clock), as
    /// [`gyrocal_io::gyro::read_gyro`] would read them (saturated samples flagged).
    pub gyro: Vec<GyroSample>,
    /// The gyro's true error model (`None` without a gyro), its bias the constant one.
    pub gyro_truth: Option<GyroModel>,
    /// The mean over the attitude's time span of the gyro's slowly varying bias (bias
    /// instability and rate random walk; raw units): what a constant-bias estimate recovers
    /// on top of the constant bias (see [`SpotLevelRun::effective_gyro_truth`]).
    pub gyro_drift_mean: Vector3<f64>,
    /// Frames simulated.
    pub frames: usize,
    /// Frames without a pose: a spot off its screen or out of every camera's image (the
    /// motion's ranges allow it), or the association failed.
    pub frames_without_pose: usize,
    /// Of those, the frames in which every spot was seen by a camera: the pipeline lost them.
    pub frames_lost: usize,
    /// The first failure, if any.
    pub first_failure: Option<String>,
    /// Camera-clock stamp of the first frame (ns): the epoch of the times above.
    pub epoch_ns: u64,
    /// The blobs of every posed frame (same order as `attitude`), as the image pipeline would
    /// have detected them: what the uncertainty budget poses again.
    pub frame_blobs: Vec<FrameBlobs>,
}

/// The true error model of a simulated gyro, as `gyrocal_core::gyro` parametrises it. The
/// core's g-squared term has five products, not the simulator's six: gravity's specific force
/// has `fx^2 + fy^2 + fz^2 = g^2` at every attitude, so the physical `fz^2` column `D_zz` is
/// folded into the squares' (`D_xx - D_zz`, `D_yy - D_zz`) and into the bias (`D_zz g^2`),
/// which gives the same output at every attitude.
pub fn gyro_truth(g: &GyroOptions) -> GyroModel {
    let d = &g.g_squared;
    let g2 = g.gravity * g.gravity;
    GyroModel {
        k: g.k_matrix(),
        bias: Vector3::from_fn(|i, _| g.bias[i] + d[i][2] * g2),
        g_sensitivity: g.g_matrix(),
        time_offset_s: g.clock_offset_s,
        asymmetry: Vector3::from(g.asymmetry),
        nonlinearity_quadratic: Vector3::from(g.nonlinearity_quadratic),
        nonlinearity_cubic: Vector3::from(g.nonlinearity_cubic),
        // The core's products [xx, yy, xy, xz, yz] from the physical [xx, yy, zz, xy, xz, yz].
        g_squared: SMatrix::<f64, 3, G2_PRODUCTS>::from_fn(|i, p| match p {
            0 | 1 => d[i][p] - d[i][2],
            _ => d[i][p + 1],
        }),
        ..GyroModel::IDEAL
    }
}

/// Simulates `options` on `rig` at the spot level (see the module documentation). The frames
/// are those of the spot sequence of [`crate::simulate`] with the same options: the
/// calibration sequence's frames come first in time but are not simulated.
pub fn simulate_spot_level(rig: &Rig, options: &SimOptions) -> Result<SpotLevelRun, SimError> {
    simulate_spot_level_measured(rig, options, None)
}

/// What the rig is measured with when it is not its truth: calibrated cameras and measured
/// beam angles, with their errors.
#[derive(Debug, Clone, PartialEq)]
pub struct Measuring {
    /// The cameras (rig order).
    pub cameras: Vec<Camera>,
    /// The beams' angles.
    pub beams: BeamGeometry,
}

/// [`simulate_spot_level`] with the spots associated and posed by `measuring` (calibrated
/// cameras, measured beams) instead of the true cameras and beams that place them: the
/// attitude then carries the reference's errors, as a real rig's does.
pub fn simulate_spot_level_measured(
    rig: &Rig,
    options: &SimOptions,
    measuring: Option<&Measuring>,
) -> Result<SpotLevelRun, SimError> {
    let cameras = checked_true_cameras(rig, options)?;
    let mut pipeline = PipelineOptions::for_rig(rig);
    let measuring_cameras = match measuring {
        Some(m) if m.cameras.len() != cameras.len() => {
            return Err(SimError::Rig(format!(
                "{} measuring cameras for the rig's {}",
                m.cameras.len(),
                cameras.len()
            )));
        }
        Some(m) => {
            pipeline.association.attitude.geometry = m.beams;
            &m.cameras
        }
        None => &cameras,
    };
    let views = RigViews::new(rig).map_err(SimError::Rig)?;
    let axes = [rig.screen1.axes(), rig.screen2.axes()];
    let sensor = options.sensor_model();
    let separation = options
        .separation_mm
        .or(rig.beams.separation_mm)
        .unwrap_or(0.0);
    let motion = Motion::random(&options.motion, &mut StdRng::seed_from_u64(options.seed));
    // The same frame numbering and stamps as the rendered simulation.
    let n_cal = rig.all_markers().len() as u64 * u64::from(options.frames_per_marker);
    let n_spot = (options.duration_s * options.rate_hz).round() as u64;
    let stamp = |k: u64| options.start_time_ns + (k as f64 * 1e9 / options.rate_hz).round() as u64;
    let epoch_ns = stamp(n_cal);
    // A noise stream of its own, apart from the images' and the gyro's.
    let mut rng = StdRng::seed_from_u64(options.seed ^ 0x5350_4f54_4c45_5645);
    let mut run = SpotLevelRun {
        attitude: Vec::with_capacity(n_spot as usize),
        true_attitude: Vec::with_capacity(n_spot as usize),
        gyro: Vec::new(),
        gyro_truth: options.gyro.as_ref().map(gyro_truth),
        gyro_drift_mean: Vector3::zeros(),
        frames: n_spot as usize,
        frames_without_pose: 0,
        frames_lost: 0,
        first_failure: None,
        epoch_ns,
        frame_blobs: Vec::new(),
    };
    let mut blobs: Vec<Vec<PixelSpot>> = vec![Vec::new(); cameras.len()];
    let mut bounds = Bounds(vec![None; 4 * cameras.len()]);
    for k in n_cal..n_cal + n_spot {
        let ns = stamp(k);
        let t = (ns - options.start_time_ns) as f64 * 1e-9;
        let state = motion.state(t);
        let (spots, inside) = rig
            .beam_spots(&state.matrix, &state.origin, separation)
            .ok_or_else(|| {
                SimError::Rig(format!("a beam is parallel to the screens at t = {t} s"))
            })?;
        let mut seen = [false; 4];
        for (c, (cam, rc)) in cameras.iter().zip(&rig.cameras).enumerate() {
            blobs[c].clear();
            let ax = axes[usize::from(rc.watches == ScreenId::Screen2)];
            for s in rc.watches.spot_indices() {
                if !inside[s] {
                    continue;
                }
                let blob = spot_blob(options, &spots, s, ax);
                let Some(spot) = image_spot(cam, &blob) else {
                    continue;
                };
                let truth = Vector2::new(spot.u, spot.v);
                if !in_image(cam, &truth) {
                    continue;
                }
                let Some(cov) = bounds.get(c * 4 + s, &spot, &sensor) else {
                    continue;
                };
                blobs[c].push(PixelSpot {
                    pixel: truth + correlated_normal(&cov, &mut rng),
                    covariance: cov,
                });
                seen[s] = true;
            }
        }
        match views.associate(measuring_cameras, &blobs, &pipeline.association, None) {
            Ok(a) => {
                run.attitude.push(AttitudeSample {
                    t_s: (ns - epoch_ns) as f64 * 1e-9,
                    matrix: a.pose.attitude.matrix,
                    covariance: a.pose.attitude.rotation_covariance_body(),
                });
                run.true_attitude.push(state.matrix);
                run.frame_blobs.push(FrameBlobs {
                    stamp_ns: i128::from(ns),
                    blobs: blobs.clone(),
                });
            }
            Err(e) => {
                run.frames_without_pose += 1;
                run.frames_lost += usize::from(seen.iter().all(|&v| v));
                if run.first_failure.is_none() {
                    run.first_failure = Some(format!("frame {k} (t = {t:.3} s): {e}"));
                }
            }
        }
    }
    if let Some(g) = &options.gyro {
        // The rendered simulation's gyro stream: the same end (the last frame period of the
        // whole recording) and the same seed.
        let end_ns = stamp(n_cal + n_spot);
        let span = match (run.attitude.first(), run.attitude.last()) {
            (Some(a), Some(b)) => (a.t_s, b.t_s),
            _ => (0.0, 0.0),
        };
        let stream = gyro_samples(&motion, options.start_time_ns, g, options.seed, end_ns);
        run.gyro_drift_mean = Vector3::from(stream.clone().mean_drift(epoch_ns, span));
        for s in stream {
            run.gyro.push(GyroSample {
                t_s: (s.stamp_ns as i128 - epoch_ns as i128) as f64 * 1e-9,
                raw: Vector3::from(s.raw),
                invalid: s.saturated.iter().any(|&b| b),
            });
        }
    }
    Ok(run)
}

impl SpotLevelRun {
    /// The gyro's error model with its bias the constant one plus the drift's mean over the
    /// recording: the truth a calibration with a constant bias is compared with.
    pub fn effective_gyro_truth(&self) -> Option<GyroModel> {
        self.gyro_truth.map(|m| GyroModel {
            bias: m.bias + self.gyro_drift_mean,
            ..m
        })
    }
}

/// The centroid bounds of each camera's view of each spot, recomputed when the spot's image
/// changed: the bound integrates the spot over its pixels (thousands of error functions, a
/// millisecond), while from one frame to the next a spot's image changes by about a percent.
/// A bound is reused while the image covariance stays within 5 % (of its trace) and the signal
/// within 5 %: the centroid errors are drawn from the same bound that is reported with them,
/// so the attitude's covariance stays exact; only the noise level lags the spot's image by at
/// most those 5 % (the bound's dependence on the sub-pixel position is smaller still for the
/// well-sampled spots of a working rig).
struct Bounds(Vec<Option<CachedBound>>);

/// A bound and the spot image it was computed for: its covariance (px^2) and signal.
#[derive(Clone, Copy)]
struct CachedBound {
    shape: Matrix2<f64>,
    electrons: f64,
    bound: Matrix2<f64>,
}

impl Bounds {
    fn get(
        &mut self,
        slot: usize,
        spot: &gyrocal_core::spot::SimSpot,
        sensor: &gyrocal_core::spot::SensorModel,
    ) -> Option<Matrix2<f64>> {
        let (c, s) = (spot.angle.cos(), spot.angle.sin());
        let rot = Matrix2::new(c, -s, s, c);
        let shape =
            rot * Matrix2::new(
                spot.sigma_major * spot.sigma_major,
                0.0,
                0.0,
                spot.sigma_minor * spot.sigma_minor,
            ) * rot.transpose();
        if let Some(c) = &self.0[slot]
            && (shape - c.shape).amax() < 0.05 * shape.trace()
            && (spot.electrons / c.electrons - 1.0).abs() < 0.05
        {
            return Some(c.bound);
        }
        let bound = centroid_cramer_rao(spot, sensor)?;
        self.0[slot] = Some(CachedBound {
            shape,
            electrons: spot.electrons,
            bound,
        });
        Some(bound)
    }
}

/// A draw from `N(0, cov)` (`cov` 2 x 2, positive semi-definite).
fn correlated_normal(cov: &Matrix2<f64>, rng: &mut StdRng) -> Vector2<f64> {
    let (a, b, c) = (cov[(0, 0)], 0.5 * (cov[(0, 1)] + cov[(1, 0)]), cov[(1, 1)]);
    // Cholesky by hand: l11 = sqrt(a), l21 = b / l11, l22 = sqrt(c - l21^2).
    let l11 = a.max(0.0).sqrt();
    let l21 = if l11 > 0.0 { b / l11 } else { 0.0 };
    let l22 = (c - l21 * l21).max(0.0).sqrt();
    let (z1, z2): (f64, f64) = (StandardNormal.sample(rng), StandardNormal.sample(rng));
    Vector2::new(l11 * z1, l21 * z1 + l22 * z2)
}
