//! The gyro's side of a recording and of a calibration report: `sensor_msgs/msg/Imu` samples
//! read from a recording, attitude samples taken from the pipeline's frames or from an attitude
//! result file, and the report in the units a gyro engineer reads.
//!
//! Times: samples carry seconds relative to an epoch `t0_ns` chosen by the caller (the first
//! attitude stamp), so that f64 keeps sub-microsecond resolution; the gyro's header stamps are
//! on its own clock and the attitude's on the cameras' (the fit finds the offset).

pub mod file;
pub mod rates;
pub mod report;

pub use report::{BiasDrift, Correlation, GyroReport, LinearityReport, Value};

use crate::budget::{FrameBlobs, GyroBudget};
use crate::parallel::calibrate_gyro;
use crate::pipeline::FrameRecord;
use crate::pipeline::output::{POSE_COVARIANCE_TOPIC, SPOTS_TOPIC};
use gyrocal_core::association::PixelSpot;
use gyrocal_core::attitude::quaternion_to_matrix;
use gyrocal_core::gyro::{
    AttitudeSample, GyroFit, GyroFitOptions, GyroModel, GyroSample, N_PARAMS, residuals,
};
use gyrocal_mcap::results::{self, ResultMessage, Spots};
use gyrocal_mcap::{
    Decoded, MessageFilter, PoseWithCovarianceStamped, Recording, RecordingError, Ros2Message,
    decode,
};
use nalgebra::{Matrix2, Matrix3, Vector2, Vector3};
use std::path::Path;

/// Errors reading gyro or attitude samples.
#[derive(Debug, thiserror::Error)]
pub enum GyroReadError {
    /// The recording could not be read (boxed: large and cold).
    #[error(transparent)]
    Recording(#[from] Box<RecordingError>),
    /// A message on the topic is not what it should be.
    #[error("{path}: topic {topic}, message {index}: {message}")]
    Message {
        /// The file.
        path: String,
        /// The topic.
        topic: String,
        /// Its index on the topic.
        index: u64,
        /// What is wrong.
        message: String,
    },
    /// No samples.
    #[error("no {what} messages on topic {topic} of {path}")]
    Empty {
        /// What was looked for.
        what: &'static str,
        /// The topic.
        topic: String,
        /// The file.
        path: String,
    },
}

/// What reading the gyro found besides the samples.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct GyroReadStats {
    /// Samples read.
    pub samples: usize,
    /// Samples flagged saturated (a component at or beyond the range) or not finite.
    pub invalid: usize,
    /// Samples dropped because their stamp did not increase.
    pub out_of_order: usize,
    /// Median sample interval (s).
    pub median_interval_s: f64,
    /// For a cut recording, the offset where reading stopped (the samples before it were
    /// read; see [`gyrocal_mcap::Messages::truncated_at`]).
    pub truncated_at: Option<u64>,
}

/// Reads the `sensor_msgs/msg/Imu` samples of `topic` (angular velocity = the raw output) with
/// times `(header.stamp - t0_ns) / 1e9` s. Samples with a component of magnitude `range` or
/// more (saturated) or not finite are kept but flagged invalid; samples whose stamp does not
/// increase are dropped and counted.
pub fn read_gyro(
    recording: &Path,
    topic: &str,
    t0_ns: i128,
    range: Option<f64>,
) -> Result<(Vec<GyroSample>, GyroReadStats), GyroReadError> {
    let rec = Recording::open(recording).map_err(Box::new)?;
    let mut out: Vec<GyroSample> = Vec::new();
    let mut stats = GyroReadStats::default();
    let mut messages = rec
        .messages(&MessageFilter::all().topic(topic))
        .map_err(Box::new)?;
    for msg in messages.by_ref() {
        let msg = msg.map_err(Box::new)?;
        let imu = match decode(&msg).map_err(Box::new)? {
            Decoded::Imu(i) => i,
            other => {
                return Err(GyroReadError::Message {
                    path: recording.display().to_string(),
                    topic: topic.into(),
                    index: msg.index,
                    message: format!("not a sensor_msgs/msg/Imu ({other:?})"),
                });
            }
        };
        let t = (imu.header.stamp.as_nanos() - t0_ns) as f64 * 1e-9;
        let v = imu.angular_velocity;
        let raw = Vector3::new(v.x, v.y, v.z);
        if out.last().is_some_and(|p| !(t > p.t_s)) {
            stats.out_of_order += 1;
            continue;
        }
        let invalid = !raw.iter().all(|x| x.is_finite())
            || range.is_some_and(|r| raw.iter().any(|x| x.abs() >= r));
        stats.invalid += usize::from(invalid);
        out.push(GyroSample {
            t_s: t,
            raw,
            invalid,
        });
    }
    if out.is_empty() {
        return Err(GyroReadError::Empty {
            what: "sensor_msgs/msg/Imu",
            topic: topic.into(),
            path: recording.display().to_string(),
        });
    }
    stats.samples = out.len();
    stats.truncated_at = messages.truncated_at();
    let mut gaps: Vec<f64> = out.windows(2).map(|w| w[1].t_s - w[0].t_s).collect();
    gaps.sort_by(f64::total_cmp);
    stats.median_interval_s = gaps.get(gaps.len() / 2).copied().unwrap_or(0.0);
    Ok((out, stats))
}

/// The attitude sample of a posed frame, time relative to `t0_ns`.
pub fn attitude_sample(r: &FrameRecord, t0_ns: i128) -> Option<AttitudeSample> {
    let a = r.result.as_ref().ok()?;
    Some(AttitudeSample {
        t_s: (r.stamp_ns - t0_ns) as f64 * 1e-9,
        matrix: a.pose.attitude.matrix,
        covariance: a.pose.attitude.rotation_covariance_body(),
    })
}

/// Reads the attitude samples of an attitude result (`gyrocal attitude`'s MCAP): the
/// `geometry_msgs/msg/PoseWithCovarianceStamped` messages of [`POSE_COVARIANCE_TOPIC`] (the
/// body-to-world orientation and the world-frame rotation covariance, turned into `B` and the
/// body-frame covariance). Returns the samples and the epoch used (the first stamp, ns).
pub fn read_attitude(path: &Path) -> Result<(Vec<AttitudeSample>, i128), GyroReadError> {
    let rec = Recording::open(path).map_err(Box::new)?;
    let mut out = Vec::new();
    let mut t0 = None;
    let mut last: Option<i128> = None;
    for msg in rec
        .messages(&MessageFilter::all().topic(POSE_COVARIANCE_TOPIC))
        .map_err(Box::new)?
    {
        let msg = msg.map_err(Box::new)?;
        let bad = |message: String| GyroReadError::Message {
            path: path.display().to_string(),
            topic: POSE_COVARIANCE_TOPIC.into(),
            index: msg.index,
            message,
        };
        let p = PoseWithCovarianceStamped::from_cdr(&msg.data).map_err(|e| bad(e.to_string()))?;
        let stamp = p.header.stamp.as_nanos();
        // The fit needs increasing times; `gyrocal attitude` writes them so, and a file that
        // does not is damaged or was written by other means: say which message.
        if let Some(prev) = last
            && stamp <= prev
        {
            return Err(bad(format!(
                "stamp {stamp} ns does not come after the previous message's {prev} ns (out of \
                 order or duplicated)"
            )));
        }
        last = Some(stamp);
        let t0 = *t0.get_or_insert(stamp);
        let q = p.orientation;
        // The message carries the body-to-world orientation, the conjugate of B's quaternion.
        let b = quaternion_to_matrix(&[q.w, -q.x, -q.y, -q.z]).map_err(|e| bad(e.to_string()))?;
        let c = Matrix3::from_fn(|i, j| p.covariance[6 * (i + 3) + j + 3]);
        out.push(AttitudeSample {
            t_s: (stamp - t0) as f64 * 1e-9,
            matrix: b,
            covariance: b * c * b.transpose(),
        });
    }
    let Some(t0) = t0 else {
        return Err(GyroReadError::Empty {
            what: "geometry_msgs/msg/PoseWithCovarianceStamped",
            topic: POSE_COVARIANCE_TOPIC.into(),
            path: path.display().to_string(),
        });
    };
    Ok((out, t0))
}

/// Reads the blobs of every posed frame of an attitude result (the `gyrocal.Spots` messages of
/// [`SPOTS_TOPIC`], in stamp order): what the uncertainty budget poses again with the
/// reference moved. `camera_ids` gives the rig's order; a camera missing from a message, or a
/// blob without its pixel and covariance, is an error naming the message.
pub fn read_frame_blobs(
    path: &Path,
    camera_ids: &[String],
) -> Result<Vec<FrameBlobs>, GyroReadError> {
    let rec = Recording::open(path).map_err(Box::new)?;
    let mut out = Vec::new();
    for msg in rec
        .messages(&MessageFilter::all().topic(SPOTS_TOPIC))
        .map_err(Box::new)?
    {
        let msg = msg.map_err(Box::new)?;
        let bad = |message: String| GyroReadError::Message {
            path: path.display().to_string(),
            topic: SPOTS_TOPIC.into(),
            index: msg.index,
            message,
        };
        let m = Spots::decode_message(&msg.data).map_err(&bad)?;
        let mut blobs = Vec::with_capacity(camera_ids.len());
        for id in camera_ids {
            let b = m.cameras.iter().find(|c| &c.camera == id).ok_or_else(|| {
                bad(format!(
                    "no blobs of camera `{id}` (is it this rig's result?)"
                ))
            })?;
            let mut spots = Vec::with_capacity(b.blobs.len());
            for (k, b) in b.blobs.iter().enumerate() {
                let c = &b.covariance_px2;
                if c.len() != 4 {
                    return Err(bad(format!(
                        "camera `{id}` blob {k}: covariance_px2 has {} numbers where 4 are expected",
                        c.len()
                    )));
                }
                spots.push(PixelSpot {
                    pixel: Vector2::new(b.u_px, b.v_px),
                    covariance: Matrix2::new(c[0], c[1], c[2], c[3]),
                });
            }
            blobs.push(spots);
        }
        out.push(FrameBlobs {
            stamp_ns: results::stamp_ns(m.timestamp.as_ref()),
            blobs,
        });
    }
    Ok(out)
}

/// The NSE of a fit's estimated parameters against the true model (mean = the number of
/// estimated parameters when the covariance is right), and that number.
pub fn check_gyro(fit: &GyroFit, truth: &GyroModel) -> Option<(f64, usize)> {
    check_gyro_with(fit, &fit.covariance, truth)
}

/// [`check_gyro`] with covariance `cov` (the budget's total, say) instead of the fit's.
pub fn check_gyro_with(
    fit: &GyroFit,
    cov: &nalgebra::SMatrix<f64, N_PARAMS, N_PARAMS>,
    truth: &GyroModel,
) -> Option<(f64, usize)> {
    let free: Vec<usize> = (0..N_PARAMS).filter(|&p| fit.terms.free(p)).collect();
    let n = free.len();
    // The truth's drift polynomial about the fit's epoch, so that the biases compare.
    let e = fit.model.to_vector() - truth.with_bias_epoch(fit.model.bias_epoch_s).to_vector();
    let c = nalgebra::DMatrix::from_fn(n, n, |i, j| cov[(free[i], free[j])]);
    let v = nalgebra::DVector::from_fn(n, |i, _| e[free[i]]);
    let inv = c.cholesky()?.inverse();
    Some(((v.transpose() * inv * v)[(0, 0)], n))
}

/// One noise term read from the Allan deviation, with its interval (1 sigma).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct NoiseValue {
    /// The estimate.
    pub value: f64,
    /// Lower end of its 1-sigma interval.
    pub lower: f64,
    /// Upper end.
    pub upper: f64,
    /// Averaging time where the term dominates (s).
    pub tau_s: f64,
}

/// The Allan deviation of the gyro's error about the fitted model, per axis, and the noise
/// read from it. The error is the residual rotation of consecutive attitude intervals
/// accumulated into an angle: it holds the gyro's noise and the attitude's (white angle noise,
/// the ADEV's -1 slope at short averaging times).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct AllanReport {
    /// Averaging times (s).
    pub taus_s: Vec<f64>,
    /// ADEV per axis (rad/s), `adev[k][axis]`.
    pub adev_rad_s: Vec<[f64; 3]>,
    /// Angle random walk per axis (deg/sqrt(h)); `None` where the curve does not show it.
    pub angle_random_walk_deg_sqrt_h: [Option<NoiseValue>; 3],
    /// Bias instability per axis (deg/h): the flat region's value (an upper bound when the
    /// curve has no minimum inside the range).
    pub bias_instability_deg_h: [NoiseValue; 3],
    /// Whether a minimum was seen inside the range, per axis.
    pub bias_instability_seen: [bool; 3],
    /// Rate random walk per axis (deg/h/sqrt(h)); `None`: needs a longer recording.
    pub rate_random_walk_deg_h_sqrt_h: [Option<NoiseValue>; 3],
    /// White angle noise per axis (arcsec), the attitude reference's.
    pub white_angle_arcsec: [Option<NoiseValue>; 3],
}

/// The overlapping Allan deviation of `model`'s residual angle per body axis, before any noise
/// is read from it.
#[derive(Debug, Clone, PartialEq)]
pub struct ResidualAllan {
    /// Averaging times (s): octaves of the mean interval.
    pub taus_s: Vec<f64>,
    /// ADEV per axis (rad/s), `adev[k][axis]`.
    pub adev_rad_s: Vec<[f64; 3]>,
    /// Second differences behind each point (what the noise fit's confidence needs).
    pub counts: Vec<usize>,
    /// Intervals of the run the curve comes from.
    pub intervals: usize,
}

/// Why the residual Allan deviation could not be computed.
#[derive(Debug, Clone, thiserror::Error)]
pub enum ResidualAllanError {
    /// The residuals could not be computed (the fit's own input errors).
    #[error(transparent)]
    Gyro(#[from] gyrocal_core::gyro::GyroError),
    /// The Allan deviation refused the series.
    #[error("Allan deviation of the residual: {0}")]
    Allan(#[from] gyrocal_core::gyro::allan::AllanError),
}

/// The overlapping Allan deviation per body axis of `model`'s residual angle: the residual
/// rotations of consecutive attitude intervals summed into an angle series, one sample per
/// attitude. The command line and the Python bindings both report this curve.
///
/// Only the longest run of intervals that follow each other without a gap is used (as
/// [`gyrocal_core::gyro::estimate_attitude_noise`] tells consecutive intervals): chaining the
/// residuals across a skipped interval would treat samples either side of the gap as one
/// `tau0` apart, which shortens every averaging time after it and biases the curve. Within
/// the run the intervals are contiguous, so their mean is the exact average spacing of the
/// angle samples (a dropped frame, a double interval, counts at its true length), which the
/// median would not be. Empty when the run is shorter than two intervals.
pub fn residual_allan(
    att: &[AttitudeSample],
    gyro: &[GyroSample],
    model: &GyroModel,
    options: &GyroFitOptions,
) -> Result<ResidualAllan, ResidualAllanError> {
    use gyrocal_core::gyro::allan::{
        MAX_OCTAVE_FACTORS, octave_factors, overlapping_adev_from_angle,
    };
    let mut visited: Vec<(f64, Vector3<f64>, f64)> = Vec::with_capacity(att.len());
    residuals(att, gyro, model, options, &mut |t, r, h| {
        visited.push((t, *r, h))
    })?;
    let follows = |a: &(f64, Vector3<f64>, f64), b: &(f64, Vector3<f64>, f64)| {
        (b.0 - a.0 - 0.5 * (a.2 + b.2)).abs() < 1e-6 * (a.2 + b.2)
    };
    let (mut best, mut start) = ((0, 0), 0);
    for i in 0..visited.len() {
        if i > 0 && !follows(&visited[i - 1], &visited[i]) {
            start = i;
        }
        if i + 1 - start > best.1 - best.0 {
            best = (start, i + 1);
        }
    }
    let run = &visited[best.0..best.1];
    let mut out = ResidualAllan {
        taus_s: Vec::new(),
        adev_rad_s: Vec::new(),
        counts: Vec::new(),
        intervals: run.len(),
    };
    if run.len() < 2 {
        return Ok(out);
    }
    let tau0 = run.iter().map(|v| v.2).sum::<f64>() / run.len() as f64;
    let n = run.len() + 1;
    let mut factors = [0usize; MAX_OCTAVE_FACTORS];
    let k = octave_factors(n, &mut factors);
    let mut taus = vec![0.0; k];
    let mut adev = vec![[0.0; 3]; k];
    let mut counts = vec![0usize; k];
    let mut written = 0;
    let mut angle = vec![0.0; n];
    let mut dev = vec![0.0; k];
    for axis in 0..3 {
        for (i, v) in run.iter().enumerate() {
            angle[i + 1] = angle[i] + v.1[axis];
        }
        written = overlapping_adev_from_angle(
            &angle,
            tau0,
            &factors[..k],
            &mut taus,
            &mut dev,
            &mut counts,
        )?;
        for (row, d) in adev.iter_mut().zip(&dev) {
            row[axis] = *d;
        }
    }
    taus.truncate(written);
    adev.truncate(written);
    counts.truncate(written);
    out.taus_s = taus;
    out.adev_rad_s = adev;
    out.counts = counts;
    Ok(out)
}

/// The Allan report of `model`'s residuals ([`residual_allan`]), or `None` when the gap-free
/// run is too short (fewer than 64 intervals) or the residuals cannot be computed.
pub fn allan_report(
    att: &[AttitudeSample],
    gyro: &[GyroSample],
    model: &GyroModel,
    options: &GyroFitOptions,
) -> Option<AllanReport> {
    use gyrocal_core::gyro::allan::fit_noise;
    let curve = residual_allan(att, gyro, model, options).ok()?;
    if curve.intervals < 64 {
        return None;
    }
    let n = curve.intervals + 1;
    let fits: Vec<_> = (0..3)
        .map(|axis| {
            let d: Vec<f64> = curve.adev_rad_s.iter().map(|row| row[axis]).collect();
            fit_noise(&curve.taus_s, &d, &curve.counts, n).ok()
        })
        .collect();
    let (taus, adev) = (curve.taus_s, curve.adev_rad_s);
    let deg = 180.0 / std::f64::consts::PI;
    let scaled = |e: Option<gyrocal_core::gyro::allan::Estimate>, f: f64| {
        e.map(|e| NoiseValue {
            value: e.value * f,
            lower: e.lower * f,
            upper: e.upper * f,
            tau_s: e.tau_s,
        })
    };
    let get = |axis: usize| fits[axis].as_ref();
    Some(AllanReport {
        taus_s: taus,
        adev_rad_s: adev,
        angle_random_walk_deg_sqrt_h: std::array::from_fn(|a| {
            get(a).and_then(|f| scaled(f.angle_random_walk, deg * 60.0))
        }),
        bias_instability_deg_h: std::array::from_fn(|a| {
            get(a).map_or(
                NoiseValue {
                    value: f64::NAN,
                    lower: f64::NAN,
                    upper: f64::NAN,
                    tau_s: f64::NAN,
                },
                |f| {
                    let b = &f.bias_instability;
                    NoiseValue {
                        value: b.value * deg * 3600.0,
                        lower: b.lower * deg * 3600.0,
                        upper: b.upper * deg * 3600.0,
                        tau_s: b.tau_s,
                    }
                },
            )
        }),
        bias_instability_seen: std::array::from_fn(|a| {
            get(a).is_some_and(|f| f.bias_instability.interior)
        }),
        rate_random_walk_deg_h_sqrt_h: std::array::from_fn(|a| {
            get(a).and_then(|f| scaled(f.rate_random_walk, deg * 3600.0 * 60.0))
        }),
        white_angle_arcsec: std::array::from_fn(|a| {
            get(a).and_then(|f| scaled(f.white_angle, deg * 3600.0))
        }),
    })
}

/// The fit, the report and a hold-out check: the model fitted on the first 70 % of the
/// attitude predicts the rest (its residual RMS there against the fit's own).
#[derive(Debug, Clone)]
pub struct GyroResult {
    /// The fit on all samples.
    pub fit: GyroFit,
    /// The report.
    pub report: GyroReport,
    /// Gyro reading statistics.
    pub stats: GyroReadStats,
    /// Residual RMS (arcsec) of the 70 % fit over its own intervals and over the held-out 30 %.
    pub holdout_arcsec: Option<(f64, f64)>,
    /// The Allan deviation of the residuals and the noise read from it.
    pub allan: Option<AllanReport>,
    /// The uncertainty budget, when the reference's was made.
    pub budget: Option<GyroBudget>,
}

/// Calibrates the gyro from attitude and gyro samples, with the report, the hold-out check and
/// the Allan deviation of the residuals.
pub fn fit_gyro(
    att: &[AttitudeSample],
    gyro: &[GyroSample],
    stats: GyroReadStats,
    options: &GyroFitOptions,
) -> Result<GyroResult, gyrocal_core::gyro::GyroError> {
    let fit = calibrate_gyro(att, gyro, options)?;
    let report = GyroReport::new(&fit);
    let cut = att.len() * 7 / 10;
    let arcsec = std::f64::consts::PI / 180.0 / 3600.0;
    let rms = |part: &[AttitudeSample], model: &GyroModel| {
        let (mut s, mut n) = (0.0, 0usize);
        residuals(part, gyro, model, options, &mut |_, r, _| {
            s += r.norm_squared();
            n += 1;
        })
        .ok()
        .filter(|_| n > 0)
        .map(|_| (s / (3 * n) as f64).sqrt() / arcsec)
    };
    let holdout = calibrate_gyro(&att[..cut], gyro, options)
        .ok()
        .and_then(|f| Some((rms(&att[..cut], &f.model)?, rms(&att[cut..], &f.model)?)));
    let allan = allan_report(att, gyro, &fit.model, options);
    Ok(GyroResult {
        fit,
        report,
        stats,
        holdout_arcsec: holdout,
        allan,
        budget: None,
    })
}

impl GyroResult {
    /// The result with the reference's budget: the report's values gain their reference and
    /// total standard deviations and their shares by source.
    pub fn with_budget(mut self, budget: GyroBudget) -> Self {
        self.report = GyroReport::with_budget(&self.fit, &budget);
        self.budget = Some(budget);
        self
    }

    /// The result as JSON.
    pub fn to_json(&self) -> serde_json::Value {
        let r = self;
        serde_json::json!({
            "report": r.report,
            "gyro": r.stats,
            "rate_noise_psd_rad2_s": r.fit.rate_noise_psd,
            "coarse_time_offset_s": r.fit.coarse_time_offset_s,
            "allan": r.allan,
            "holdout": r.holdout_arcsec.map(|(a, b)| serde_json::json!({
                "fit_fraction": 0.7,
                "residual_rms_fit_arcsec": a,
                "residual_rms_holdout_arcsec": b,
            })),
            // The fit in the model's own units with its covariance, and the budget's standard
            // deviations of those parameters, so that the report reads back exactly
            // (`file::read_gyro_file`).
            "fit": r.fit,
            "budget_std": r.budget.as_ref().map(file::BudgetStd::new),
        })
    }
}
