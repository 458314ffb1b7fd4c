//! Tsai calibration (paper section 3.2): the radial-alignment initial values (eqs. 19-30, with
//! the slips listed in `paper-notes.md` fixed), then Levenberg-Marquardt on the 11 parameters
//! minimising the pixel reprojection error (eq. 18 as maximum likelihood under pixel noise).
//!
//! Everything here runs on borrowed slices with fixed-size normal equations accumulated point by
//! point: no heap allocation.
//!
//! The solver's parameter vector (11 entries, in this order): a rotation vector `w` applied on
//! the left of the current rotation (`R -> exp([w x]) R`, a minimal and singularity-free
//! parameterisation), the translation `T` (mm), `f` (mm), `kappa1` (1/mm^2), `Cx`, `Cy`
//! (pixels) and `sx`. Covariances are expressed in these coordinates; [`TsaiCalibration::std`]
//! maps the rotation part to Willson's Euler angles.

use crate::camera::{Camera, CameraError, Sensor};
use crate::damping::Damping;
use crate::math::{abs, invert_spd, solve_spd, sq, sqrt};
use crate::rotation::{exp_so3, nearest_rotation, skew, tsai_euler_jacobian};
use nalgebra::{Matrix3, SMatrix, SVector, SymmetricEigen, Vector2, Vector3};

/// Number of parameters of the full model.
pub const N_PARAMS: usize = 11;

/// Which of Tsai's two calibration variants to use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Variant {
    /// Points spanning a volume (Tsai's non-coplanar method; the paper's section 3.2).
    NonCoplanar,
    /// Points on one plane, such as markers on a screen (Tsai's coplanar method; `sx` cannot
    /// be determined and is held fixed).
    Coplanar,
}

impl Variant {
    /// Fewest points the variant's linear stage needs.
    pub fn min_points(self) -> usize {
        match self {
            Variant::NonCoplanar => 7,
            Variant::Coplanar => 5,
        }
    }
    /// Lower-case name used in files and messages.
    pub fn name(self) -> &'static str {
        match self {
            Variant::NonCoplanar => "non-coplanar",
            Variant::Coplanar => "coplanar",
        }
    }
}

impl core::fmt::Display for Variant {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}

/// A parameter (or, for the rotation, a group of three) that can be held fixed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Param {
    /// The three rotation angles together.
    Rotation,
    /// Translation along camera x.
    Tx,
    /// Translation along camera y.
    Ty,
    /// Translation along the optical axis.
    Tz,
    /// Focal length.
    F,
    /// Radial distortion.
    Kappa1,
    /// Image centre x.
    Cx,
    /// Image centre y.
    Cy,
    /// Horizontal scale factor.
    Sx,
}

impl Param {
    /// Every parameter, in the solver's order.
    pub const ALL: [Param; 9] = [
        Param::Rotation,
        Param::Tx,
        Param::Ty,
        Param::Tz,
        Param::F,
        Param::Kappa1,
        Param::Cx,
        Param::Cy,
        Param::Sx,
    ];

    /// The name used on the command line, in Python and in JSON.
    pub fn name(self) -> &'static str {
        match self {
            Param::Rotation => "rotation",
            Param::Tx => "tx",
            Param::Ty => "ty",
            Param::Tz => "tz",
            Param::F => "f",
            Param::Kappa1 => "kappa1",
            Param::Cx => "cx",
            Param::Cy => "cy",
            Param::Sx => "sx",
        }
    }

    /// Parses a name as printed by [`Param::name`] (case-insensitive).
    pub fn from_name(name: &str) -> Option<Param> {
        Param::ALL
            .into_iter()
            .find(|p| p.name().eq_ignore_ascii_case(name))
    }

    /// Solver indices of the parameter.
    pub fn indices(self) -> core::ops::Range<usize> {
        match self {
            Param::Rotation => 0..3,
            Param::Tx => 3..4,
            Param::Ty => 4..5,
            Param::Tz => 5..6,
            Param::F => 6..7,
            Param::Kappa1 => 7..8,
            Param::Cx => 8..9,
            Param::Cy => 9..10,
            Param::Sx => 10..11,
        }
    }
}

/// A set of [`Param`]s.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub struct ParamSet(u16);

impl ParamSet {
    /// No parameter.
    pub const EMPTY: ParamSet = ParamSet(0);

    /// The set with `p` added.
    #[must_use]
    pub fn with(self, p: Param) -> ParamSet {
        let mut bits = self.0;
        for i in p.indices() {
            bits |= 1 << i;
        }
        ParamSet(bits)
    }
    /// Whether `p` is in the set.
    pub fn contains(self, p: Param) -> bool {
        p.indices().all(|i| self.0 & (1 << i) != 0)
    }
    /// Whether solver index `i` is in the set.
    pub fn contains_index(self, i: usize) -> bool {
        self.0 & (1 << i) != 0
    }
    /// Number of solver indices in the set.
    pub fn count(self) -> usize {
        self.0.count_ones() as usize
    }
    /// The union of two sets.
    #[must_use]
    pub fn union(self, other: ParamSet) -> ParamSet {
        ParamSet(self.0 | other.0)
    }
    /// Every parameter not in the set.
    #[must_use]
    pub fn complement(self) -> ParamSet {
        ParamSet(!self.0 & ((1 << N_PARAMS) - 1))
    }
}

/// Values to start from, or to hold when the parameter is fixed. `None` means "estimate the
/// starting value" (the linear stage; `kappa1 = 0`; the sensor's nominal centre; `sx = 1`).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct InitialValues {
    /// Focal length (mm).
    pub f: Option<f64>,
    /// Radial distortion (1/mm^2).
    pub kappa1: Option<f64>,
    /// Image centre x (pixels). Also the centre assumed by the linear stage.
    pub cx: Option<f64>,
    /// Image centre y (pixels). Also the centre assumed by the linear stage.
    pub cy: Option<f64>,
    /// Scale factor. Also the value assumed by the coplanar linear stage.
    pub sx: Option<f64>,
    /// Translation world to camera (mm), per component.
    pub translation: [Option<f64>; 3],
    /// Rotation world to camera.
    pub rotation: Option<Matrix3<f64>>,
}

/// A robust loss on each point's reprojection distance `r` (pixels), applied by iteratively
/// reweighted least squares. After the robust fit, points farther than the rejection distance
/// are dropped and the remaining points are refitted by plain least squares, so that the
/// reported covariance has its usual meaning.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum RobustLoss {
    /// Quadratic up to `scale_px`, linear beyond.
    Huber {
        /// Transition distance (pixels).
        scale_px: f64,
    },
    /// `s^2 ln(1 + r^2 / s^2)`: outliers lose influence entirely.
    Cauchy {
        /// Scale `s` (pixels).
        scale_px: f64,
    },
}

impl RobustLoss {
    fn scale(self) -> f64 {
        match self {
            RobustLoss::Huber { scale_px } | RobustLoss::Cauchy { scale_px } => scale_px,
        }
    }
    /// `(rho(r), weight(r))` with `rho(r) = r^2` near zero and `weight = rho'(r) / (2 r)`.
    fn rho_weight(self, r2: f64) -> (f64, f64) {
        match self {
            RobustLoss::Huber { scale_px: s } => {
                if r2 <= s * s {
                    (r2, 1.0)
                } else {
                    let r = sqrt(r2);
                    (2.0 * s * r - s * s, s / r)
                }
            }
            RobustLoss::Cauchy { scale_px: s } => {
                let q = r2 / (s * s);
                (s * s * libm::log1p(q), 1.0 / (1.0 + q))
            }
        }
    }
}

/// Options of [`calibrate_tsai`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CalibrationOptions {
    /// The variant; `None` chooses from the points' geometry (coplanar when the target's
    /// thickness is below 1e-3 of its extent).
    pub variant: Option<Variant>,
    /// Parameters held at their initial values. For the coplanar variant `sx` is always fixed.
    pub fixed: ParamSet,
    /// Starting (or held) values.
    pub initial: InitialValues,
    /// Optional robust loss.
    pub robust: Option<RobustLoss>,
    /// Rejection distance after a robust fit (pixels); default three times the loss's scale.
    pub reject_px: Option<f64>,
    /// Iteration limit of Levenberg-Marquardt.
    pub max_iterations: u32,
    /// When the world origin lies so near the camera's horizontal plane that the linear stage
    /// is ill-conditioned (its divisor `Ty` is near zero), move the working origin to a target
    /// point away from that plane. With `false` such data is an error.
    pub recentre_origin: bool,
}

impl Default for CalibrationOptions {
    fn default() -> Self {
        CalibrationOptions {
            variant: None,
            fixed: ParamSet::EMPTY,
            initial: InitialValues::default(),
            robust: None,
            reject_px: None,
            max_iterations: 200,
            recentre_origin: true,
        }
    }
}

/// Why a calibration failed; each message says what to do.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum CalibrationError {
    /// `world` and `image` have different lengths.
    #[error("{world} world points but {image} image points: give one image point per world point")]
    LengthMismatch {
        /// Number of world points.
        world: usize,
        /// Number of image points.
        image: usize,
    },
    /// The survey sensitivity's output does not match the points
    /// ([`crate::survey::survey_sensitivity`]).
    #[error("{points} points but room for the survey sensitivity of {outputs}")]
    SurveyLengthMismatch {
        /// Number of points.
        points: usize,
        /// Number of output blocks.
        outputs: usize,
    },
    /// Too few points for the variant (or for the free parameters).
    #[error(
        "{got} points are too few for the {variant} variant with {free} free parameters: it \
         needs at least {need}; add points or fix parameters"
    )]
    TooFewPoints {
        /// The variant.
        variant: Variant,
        /// Points given (after rejection).
        got: usize,
        /// Points needed.
        need: usize,
        /// Free parameters.
        free: usize,
    },
    /// A coordinate is NaN or infinite.
    #[error("{what} point {index} has a non-finite coordinate (NaN or infinity); remove or fix it")]
    NonFinite {
        /// `"world"` or `"image"`.
        what: &'static str,
        /// Index of the point.
        index: usize,
    },
    /// The non-coplanar variant was asked for on points that lie in a plane.
    #[error(
        "the points are coplanar (thickness {thickness_ratio:.2e} of their extent): the \
         non-coplanar method cannot separate f from Tz; use the coplanar variant"
    )]
    CoplanarPoints {
        /// Smallest over largest principal extent.
        thickness_ratio: f64,
    },
    /// The coplanar variant was asked for on points that do not lie in a plane.
    #[error(
        "the points are not coplanar (thickness {thickness_ratio:.2e} of their extent); use the \
         non-coplanar variant"
    )]
    NotCoplanar {
        /// Smallest over largest principal extent.
        thickness_ratio: f64,
    },
    /// The points lie on (or very near) one line.
    #[error(
        "the points are collinear (width {ratio:.2e} of their length): a line does not \
         determine a camera; use a target that spans a plane or a volume"
    )]
    CollinearPoints {
        /// Second over largest principal extent.
        ratio: f64,
    },
    /// The world origin is too close to the camera's horizontal plane for the linear stage.
    #[error(
        "the world origin lies almost in the camera's horizontal plane (|Ty| is {ratio:.2e} of \
         the target's vertical spread in the camera), so the linear stage divides by nearly \
         zero; move the world origin away from it, or enable origin recentring"
    )]
    DegenerateOrigin {
        /// `|Ty|` over the RMS camera-y coordinate of the points.
        ratio: f64,
    },
    /// The data imply a negative focal length: the world frame is left-handed, or the points
    /// are behind the camera.
    #[error(
        "the data imply a negative focal length (f = {f_mm:.4} mm): the world frame is probably \
         left-handed (flip one axis) or the points are behind the camera"
    )]
    NegativeFocalLength {
        /// The focal length found.
        f_mm: f64,
    },
    /// A point is behind the camera at the solution.
    #[error(
        "point {index} is behind the camera (depth {depth_mm:.4} mm): the world frame may be \
         left-handed, or the correspondences are wrong"
    )]
    PointBehindCamera {
        /// Index of the point.
        index: usize,
        /// Its depth (mm).
        depth_mm: f64,
    },
    /// A linear system was singular.
    #[error(
        "the {stage} is singular: the points do not determine the parameters (too few, \
         degenerate geometry, or image points all at the image centre)"
    )]
    Singular {
        /// Which stage.
        stage: &'static str,
    },
    /// The free parameters are not determined by the data at the solution.
    #[error(
        "the free parameters are not all determined by these points (singular information \
         matrix); fix some parameters (for example sx or the image centre) or add points"
    )]
    Unobservable,
    /// Levenberg-Marquardt did not converge.
    #[error(
        "no convergence after {iterations} iterations (RMS {rms_px:.4} px): check the \
         correspondences or give better initial values; with a coplanar target and little lens \
         distortion the image centre is not determined (only the distortion fixes it), so fix \
         cx and cy"
    )]
    NotConverged {
        /// Iterations made.
        iterations: u32,
        /// RMS reprojection error reached (pixels).
        rms_px: f64,
    },
    /// An option or sensor constant is invalid.
    #[error("invalid input: {0}")]
    Camera(#[from] CameraError),
    /// An option is out of range.
    #[error("invalid option `{name}`: {reason}")]
    InvalidOption {
        /// Which option.
        name: &'static str,
        /// What is wrong.
        reason: &'static str,
    },
}

/// Reprojection error statistics over the points used, in the units of Willson's
/// "distorted image plane error": per-point Euclidean distance in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct ResidualStats {
    /// Points used.
    pub n: usize,
    /// Mean distance (px).
    pub mean_px: f64,
    /// Standard deviation of the distances (px, divisor n - 1).
    pub std_px: f64,
    /// Largest distance (px).
    pub max_px: f64,
    /// Sum of squared distances (px^2).
    pub sse_px2: f64,
    /// Root mean square distance, `sqrt(sse / n)` (px).
    pub rms_px: f64,
}

/// Standard deviations of the camera parameters (same units as the parameters; angles in
/// radians). Fixed parameters have 0.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct ParameterStd {
    /// Focal length (mm).
    pub f: f64,
    /// Distortion (1/mm^2).
    pub kappa1: f64,
    /// Image centre x (px).
    pub cx: f64,
    /// Image centre y (px).
    pub cy: f64,
    /// Scale factor.
    pub sx: f64,
    /// Translation x (mm).
    pub tx: f64,
    /// Translation y (mm).
    pub ty: f64,
    /// Translation z (mm).
    pub tz: f64,
    /// Willson's Euler angle Rx (rad).
    pub rx: f64,
    /// Willson's Euler angle Ry (rad).
    pub ry: f64,
    /// Willson's Euler angle Rz (rad).
    pub rz: f64,
    /// The ratio Tz / f, which the data pin far better than either alone.
    pub tz_over_f: f64,
}

/// The result of [`calibrate_tsai`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TsaiCalibration {
    /// The calibrated camera.
    pub camera: Camera,
    /// The linear stage's camera (the initial values of the refinement).
    pub initial_camera: Camera,
    /// The variant used.
    pub variant: Variant,
    /// Parameters that were estimated.
    pub free: ParamSet,
    /// Covariance of the solver's 11 parameters (see the module documentation), scaled by the
    /// residual variance; rows and columns of fixed parameters are zero.
    pub covariance: SMatrix<f64, N_PARAMS, N_PARAMS>,
    /// Estimated pixel noise per coordinate, `sqrt(sse / (2 n - free))`.
    pub sigma_px: f64,
    /// Residual statistics over the points used.
    pub stats: ResidualStats,
    /// Iterations of the final refinement.
    pub iterations: u32,
    /// Points given.
    pub n_points: usize,
    /// Points rejected by the robust stage (0 without a robust loss).
    pub n_rejected: usize,
    /// The robust stage's camera and rejection distance, which define the rejected points.
    pub rejection: Option<(Camera, f64)>,
}

impl TsaiCalibration {
    /// Standard deviations of the parameters, with the rotation's mapped to Willson's angles.
    pub fn std(&self) -> ParameterStd {
        let c = &self.covariance;
        let sd = |i: usize| sqrt(c[(i, i)].max(0.0));
        let je = tsai_euler_jacobian(&self.camera.rotation);
        let rc: Matrix3<f64> = c.fixed_view::<3, 3>(0, 0).into_owned();
        let ec = je * rc * je.transpose();
        let (tz, f) = (self.camera.translation.z, self.camera.f);
        // d(Tz/f) = dTz / f - Tz df / f^2
        let (a, b) = (1.0 / f, -tz / (f * f));
        let var_ratio = a * a * c[(5, 5)] + b * b * c[(6, 6)] + 2.0 * a * b * c[(5, 6)];
        ParameterStd {
            rx: sqrt(ec[(0, 0)].max(0.0)),
            ry: sqrt(ec[(1, 1)].max(0.0)),
            rz: sqrt(ec[(2, 2)].max(0.0)),
            tx: sd(3),
            ty: sd(4),
            tz: sd(5),
            f: sd(6),
            kappa1: sd(7),
            cx: sd(8),
            cy: sd(9),
            sx: sd(10),
            tz_over_f: sqrt(var_ratio.max(0.0)),
        }
    }

    /// Whether point `i` of the data the calibration was made from was rejected as an outlier.
    pub fn is_rejected(&self, world: &[f64; 3], image: &[f64; 2]) -> bool {
        match &self.rejection {
            None => false,
            Some((cam, limit)) => !is_inlier(cam, world, image, *limit),
        }
    }

    /// Indices of the rejected points.
    #[cfg(feature = "alloc")]
    pub fn rejected_indices(
        &self,
        world: &[[f64; 3]],
        image: &[[f64; 2]],
    ) -> alloc::vec::Vec<usize> {
        (0..world.len().min(image.len()))
            .filter(|&i| self.is_rejected(&world[i], &image[i]))
            .collect()
    }
}

fn is_inlier(cam: &Camera, world: &[f64; 3], image: &[f64; 2], limit: f64) -> bool {
    match cam.project(&Vector3::from(*world)) {
        Ok(p) => (p - Vector2::from(*image)).norm() <= limit,
        Err(_) => false,
    }
}

/// Reprojection residuals `projected - observed` (pixels) of `camera` on the points, written to
/// `out` (same length). Points that cannot be projected get NaN.
pub fn residuals(camera: &Camera, world: &[[f64; 3]], image: &[[f64; 2]], out: &mut [[f64; 2]]) {
    for ((w, i), o) in world.iter().zip(image).zip(out.iter_mut()) {
        *o = match camera.project(&Vector3::from(*w)) {
            Ok(p) => [p.x - i[0], p.y - i[1]],
            Err(_) => [f64::NAN, f64::NAN],
        };
    }
}

/// Residual statistics of `camera` on the points (all of them).
pub fn residual_stats(camera: &Camera, world: &[[f64; 3]], image: &[[f64; 2]]) -> ResidualStats {
    stats_filtered(camera, world, image, |_, _| true)
}

fn stats_filtered(
    camera: &Camera,
    world: &[[f64; 3]],
    image: &[[f64; 2]],
    keep: impl Fn(&[f64; 3], &[f64; 2]) -> bool,
) -> ResidualStats {
    let (mut n, mut sum, mut sse, mut max) = (0usize, 0.0, 0.0, 0.0f64);
    for (w, i) in world.iter().zip(image) {
        if !keep(w, i) {
            continue;
        }
        let d = match camera.project(&Vector3::from(*w)) {
            Ok(p) => (p - Vector2::from(*i)).norm(),
            Err(_) => f64::INFINITY,
        };
        n += 1;
        sum += d;
        sse += d * d;
        max = max.max(d);
    }
    if n == 0 {
        return ResidualStats::default();
    }
    let nf = n as f64;
    let mean = sum / nf;
    let var = if n > 1 {
        (sse - nf * mean * mean) / (nf - 1.0)
    } else {
        0.0
    };
    ResidualStats {
        n,
        mean_px: mean,
        std_px: sqrt(var.max(0.0)),
        max_px: max,
        sse_px2: sse,
        rms_px: sqrt(sse / nf),
    }
}

/// Principal geometry of a point set: centroid, principal axes (columns, largest extent first,
/// right-handed) and the square roots of the principal variances.
struct Shape {
    centroid: Vector3<f64>,
    axes: Matrix3<f64>,
    extent: [f64; 3],
}

fn shape(world: &[[f64; 3]]) -> Shape {
    let n = world.len() as f64;
    let mut c = Vector3::zeros();
    for w in world {
        c += Vector3::from(*w);
    }
    c /= n;
    let mut s = Matrix3::zeros();
    for w in world {
        let d = Vector3::from(*w) - c;
        s += d * d.transpose();
    }
    s /= n;
    let eig = SymmetricEigen::new(s);
    let mut order = [0usize, 1, 2];
    order.sort_unstable_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let e1: Vector3<f64> = eig.eigenvectors.column(order[0]).into();
    let e2: Vector3<f64> = eig.eigenvectors.column(order[1]).into();
    let e3 = e1.cross(&e2);
    Shape {
        centroid: c,
        axes: Matrix3::from_columns(&[e1, e2, e3]),
        extent: [
            sqrt(eig.eigenvalues[order[0]].max(0.0)),
            sqrt(eig.eigenvalues[order[1]].max(0.0)),
            sqrt(eig.eigenvalues[order[2]].max(0.0)),
        ],
    }
}

/// Relative thickness below which a target counts as coplanar.
const COPLANAR_THICKNESS: f64 = 1e-3;
/// Relative width below which a target counts as collinear.
const COLLINEAR_WIDTH: f64 = 1e-3;
/// `|Ty|` over the RMS camera-y coordinate below which the linear stage divides by nearly zero.
const DEGENERATE_ORIGIN: f64 = 0.02;
/// Below this ratio the linear stage, though solvable, amplifies the error of the assumed image
/// centre enough to start the refinement badly; with recentring enabled the working origin is
/// moved. (The refined camera does not depend on the working origin.)
const WEAK_ORIGIN: f64 = 0.25;

/// Calibrates one camera from corresponding world points (mm) and observed pixels.
///
/// Validates the data, chooses the variant, computes initial values by Tsai's radial
/// alignment constraint (eqs. 19-30) and refines all free parameters by Levenberg-Marquardt on
/// the pixel reprojection error. Allocates nothing.
pub fn calibrate_tsai(
    world: &[[f64; 3]],
    image: &[[f64; 2]],
    sensor: &Sensor,
    options: &CalibrationOptions,
) -> Result<TsaiCalibration, CalibrationError> {
    sensor.validate()?;
    validate_options(options)?;
    if world.len() != image.len() {
        return Err(CalibrationError::LengthMismatch {
            world: world.len(),
            image: image.len(),
        });
    }
    for (index, w) in world.iter().enumerate() {
        if !w.iter().all(|v| v.is_finite()) {
            return Err(CalibrationError::NonFinite {
                what: "world",
                index,
            });
        }
    }
    for (index, p) in image.iter().enumerate() {
        if !p.iter().all(|v| v.is_finite()) {
            return Err(CalibrationError::NonFinite {
                what: "image",
                index,
            });
        }
    }
    if world.len() < 3 {
        return Err(CalibrationError::TooFewPoints {
            variant: options.variant.unwrap_or(Variant::NonCoplanar),
            got: world.len(),
            need: Variant::Coplanar.min_points(),
            free: 0,
        });
    }
    let geom = shape(world);
    let width = geom.extent[1] / geom.extent[0];
    let thickness = geom.extent[2] / geom.extent[0];
    if !(width >= COLLINEAR_WIDTH) {
        return Err(CalibrationError::CollinearPoints { ratio: width });
    }
    let variant = match options.variant {
        Some(Variant::NonCoplanar) if thickness < COPLANAR_THICKNESS => {
            return Err(CalibrationError::CoplanarPoints {
                thickness_ratio: thickness,
            });
        }
        Some(Variant::Coplanar) if thickness >= COPLANAR_THICKNESS => {
            return Err(CalibrationError::NotCoplanar {
                thickness_ratio: thickness,
            });
        }
        Some(v) => v,
        None if thickness < COPLANAR_THICKNESS => Variant::Coplanar,
        None => Variant::NonCoplanar,
    };
    let mut fixed = options.fixed;
    if variant == Variant::Coplanar {
        fixed = fixed.with(Param::Sx);
    }
    let free = fixed.complement();
    let need = variant.min_points().max(free.count() / 2 + 1);
    if world.len() < need {
        return Err(CalibrationError::TooFewPoints {
            variant,
            got: world.len(),
            need,
            free: free.count(),
        });
    }

    let initial = linear_stage(world, image, sensor, options, variant, &geom)?;
    let initial = apply_initial_overrides(initial, &options.initial);
    for (index, w) in world.iter().enumerate() {
        let depth = initial.world_to_camera(&Vector3::from(*w)).z;
        if !(depth > 0.0) {
            return Err(CalibrationError::PointBehindCamera {
                index,
                depth_mm: depth,
            });
        }
    }

    let all = |_: &[f64; 3], _: &[f64; 2]| true;
    let (camera, iterations, rejection) = match options.robust {
        None => {
            let (cam, it) = refine(
                initial,
                world,
                image,
                free,
                None,
                options.max_iterations,
                &all,
            )?;
            (cam, it, None)
        }
        Some(loss) => {
            let (robust_cam, _) = refine(
                initial,
                world,
                image,
                free,
                Some(loss),
                options.max_iterations,
                &all,
            )?;
            let limit = options.reject_px.unwrap_or(3.0 * loss.scale());
            let keep = |w: &[f64; 3], i: &[f64; 2]| is_inlier(&robust_cam, w, i, limit);
            let kept = world.iter().zip(image).filter(|(w, i)| keep(w, i)).count();
            if kept < need {
                return Err(CalibrationError::TooFewPoints {
                    variant,
                    got: kept,
                    need,
                    free: free.count(),
                });
            }
            let (cam, it) = refine(
                robust_cam,
                world,
                image,
                free,
                None,
                options.max_iterations,
                &keep,
            )?;
            (cam, it, Some((robust_cam, limit)))
        }
    };
    for (index, w) in world.iter().enumerate() {
        let depth = camera.world_to_camera(&Vector3::from(*w)).z;
        if !(depth > 0.0) {
            return Err(CalibrationError::PointBehindCamera {
                index,
                depth_mm: depth,
            });
        }
    }
    if camera.f <= 0.0 {
        return Err(CalibrationError::NegativeFocalLength { f_mm: camera.f });
    }
    let keep = |w: &[f64; 3], i: &[f64; 2]| match &rejection {
        None => true,
        Some((c, l)) => is_inlier(c, w, i, *l),
    };
    let normal =
        accumulate(&camera, world, image, None, &keep).ok_or(CalibrationError::Unobservable)?;
    let stats = stats_filtered(&camera, world, image, keep);
    let dof = 2 * stats.n - free.count();
    let sigma2 = if dof > 0 {
        normal.cost / dof as f64
    } else {
        f64::NAN
    };
    let h = restrict(&normal.h, free);
    let inv = invert_spd(&h).ok_or(CalibrationError::Unobservable)?;
    let mut covariance = SMatrix::<f64, N_PARAMS, N_PARAMS>::zeros();
    for i in 0..N_PARAMS {
        for j in 0..N_PARAMS {
            if free.contains_index(i) && free.contains_index(j) {
                covariance[(i, j)] = inv[i][j] * sigma2;
            }
        }
    }
    let n_rejected = world.len() - stats.n;
    Ok(TsaiCalibration {
        camera,
        initial_camera: initial,
        variant,
        free,
        covariance,
        sigma_px: sqrt(sigma2),
        stats,
        iterations,
        n_points: world.len(),
        n_rejected,
        rejection,
    })
}

fn validate_options(o: &CalibrationOptions) -> Result<(), CalibrationError> {
    let check = |name: &'static str, v: Option<f64>, positive: bool| match v {
        Some(x) if !x.is_finite() => Err(CalibrationError::InvalidOption {
            name,
            reason: "not finite",
        }),
        Some(x) if positive && x <= 0.0 => Err(CalibrationError::InvalidOption {
            name,
            reason: "must be positive",
        }),
        _ => Ok(()),
    };
    let iv = &o.initial;
    check("f", iv.f, true)?;
    check("kappa1", iv.kappa1, false)?;
    check("cx", iv.cx, false)?;
    check("cy", iv.cy, false)?;
    check("sx", iv.sx, true)?;
    for t in iv.translation {
        check("translation", t, false)?;
    }
    if let Some(r) = iv.rotation {
        let ortho = (r * r.transpose() - Matrix3::identity()).amax();
        if !(ortho < 1e-6) || r.determinant() < 0.0 {
            return Err(CalibrationError::InvalidOption {
                name: "rotation",
                reason: "not a rotation matrix",
            });
        }
    }
    if let Some(loss) = o.robust {
        check("robust scale", Some(loss.scale()), true)?;
    }
    check("reject_px", o.reject_px, true)?;
    if o.max_iterations == 0 {
        return Err(CalibrationError::InvalidOption {
            name: "max_iterations",
            reason: "must be at least 1",
        });
    }
    Ok(())
}

fn apply_initial_overrides(mut c: Camera, iv: &InitialValues) -> Camera {
    if let Some(v) = iv.kappa1 {
        c.kappa1 = v;
    }
    if let Some(r) = iv.rotation {
        c.rotation = nearest_rotation(&r);
    }
    for k in 0..3 {
        if let Some(t) = iv.translation[k] {
            c.translation[k] = t;
        }
    }
    c
}

/// Tsai's linear stage: radial alignment constraint for the rotation, `Tx`, `Ty` (and `sx`),
/// then a linear fit of `f` and `Tz` with `kappa1 = 0` (eq. 30).
fn linear_stage(
    world: &[[f64; 3]],
    image: &[[f64; 2]],
    sensor: &Sensor,
    options: &CalibrationOptions,
    variant: Variant,
    geom: &Shape,
) -> Result<Camera, CalibrationError> {
    let iv = &options.initial;
    let (ncx, ncy) = sensor.nominal_centre();
    let (cx, cy) = (iv.cx.unwrap_or(ncx), iv.cy.unwrap_or(ncy));
    // The coplanar method needs the points in a frame where they have z = 0: use the world
    // frame itself when they already do, else the target's principal frame.
    let (plane_rot, plane_origin) = if variant == Variant::Coplanar
        && world
            .iter()
            .any(|w| abs(w[2]) > 1e-9 * geom.extent[0].max(1.0))
    {
        (geom.axes, geom.centroid)
    } else {
        (Matrix3::identity(), Vector3::zeros())
    };
    let to_work = |w: &[f64; 3], o: &Vector3<f64>| {
        plane_rot.transpose() * (Vector3::from(*w) - plane_origin) - o
    };

    // The radial alignment equations are divided by Ty (eq. 21). Measure first, by a
    // formulation that does not divide, how far the world origin is from the camera's
    // horizontal plane; if it is too close, work from an origin at a target point instead.
    let sx0 = match variant {
        Variant::NonCoplanar => 1.0,
        Variant::Coplanar => iv.sx.unwrap_or(1.0),
    };
    let mut origin = Vector3::zeros();
    let ratio = origin_ratio(
        world,
        image,
        sensor,
        cx,
        cy,
        sx0,
        variant,
        geom.extent[0],
        &|w| to_work(w, &origin),
    );
    if ratio < WEAK_ORIGIN {
        if !options.recentre_origin {
            if ratio < DEGENERATE_ORIGIN {
                return Err(CalibrationError::DegenerateOrigin { ratio });
            }
        } else {
            // The target point imaged farthest from the centre row: its camera y is as far
            // from zero as the target allows.
            let far = (0..world.len())
                .max_by(|&a, &b| abs(image[a][1] - cy).total_cmp(&abs(image[b][1] - cy)))
                .unwrap_or(0);
            origin = plane_rot.transpose() * (Vector3::from(world[far]) - plane_origin);
        }
    }
    let rows = match variant {
        Variant::NonCoplanar => {
            radial_alignment_noncoplanar(world, image, sensor, cx, cy, &|w| to_work(w, &origin))
        }
        Variant::Coplanar => {
            radial_alignment_coplanar(world, image, sensor, cx, cy, sx0, &|w| to_work(w, &origin))
        }
    }?;
    let LinearRows { r1, r2, tx, ty, sx } = rows;
    let mut rot = nearest_rotation(&Matrix3::from_rows(&[
        r1.transpose(),
        r2.transpose(),
        r1.cross(&r2).transpose(),
    ]));
    let fixed_f = if options.fixed.contains(Param::F) {
        iv.f
    } else {
        None
    };
    let fixed_tz = if options.fixed.contains(Param::Tz) {
        iv.translation[2]
    } else {
        None
    };
    let f_and_tz = |rot: &Matrix3<f64>| {
        focal_and_depth(
            world,
            image,
            sensor,
            cx,
            cy,
            sx,
            rot,
            tx,
            ty,
            fixed_f,
            fixed_tz,
            &|w| to_work(w, &origin),
        )
    };
    let (mut f, mut tz) = f_and_tz(&rot)?;
    if f < 0.0 {
        if variant == Variant::Coplanar {
            // Tsai's coplanar sign ambiguity: the other solution has r13, r23, r31, r32 negated.
            for (i, j) in [(0, 2), (1, 2), (2, 0), (2, 1)] {
                rot[(i, j)] = -rot[(i, j)];
            }
            (f, tz) = f_and_tz(&rot)?;
        }
        if f < 0.0 {
            return Err(CalibrationError::NegativeFocalLength { f_mm: f });
        }
    }
    let f = iv.f.unwrap_or(f);
    // Back from the working frame: Pc = Rw (E^T (Pw - c) - o) + T'.
    let rw = rot * plane_rot.transpose();
    let t_work = Vector3::new(tx, ty, tz);
    let translation = t_work - rot * (plane_rot.transpose() * plane_origin + origin);
    Ok(Camera {
        sensor: *sensor,
        f,
        kappa1: 0.0,
        cx,
        cy,
        sx: iv.sx.unwrap_or(sx),
        rotation: rw,
        translation,
    })
}

struct LinearRows {
    r1: Vector3<f64>,
    r2: Vector3<f64>,
    tx: f64,
    ty: f64,
    sx: f64,
}

/// Non-coplanar radial alignment (eqs. 22-29 in Tsai's frame, where the paper's t1 is `Ty`):
/// `[yd x, yd y, yd z, yd, -xd x, -xd y, -xd z] b = xd` with
/// `b = (sx r1 / Ty, sx Tx / Ty, r2 / Ty)`.
fn radial_alignment_noncoplanar(
    world: &[[f64; 3]],
    image: &[[f64; 2]],
    sensor: &Sensor,
    cx: f64,
    cy: f64,
    work: &dyn Fn(&[f64; 3]) -> Vector3<f64>,
) -> Result<LinearRows, CalibrationError> {
    let mut ata = [[0.0; 7]; 7];
    let mut atb = [0.0; 7];
    for (w, i) in world.iter().zip(image) {
        let p = work(w);
        let xd = sensor.dpx() * (i[0] - cx);
        let yd = sensor.dpy() * (i[1] - cy);
        let row = [
            yd * p.x,
            yd * p.y,
            yd * p.z,
            yd,
            -xd * p.x,
            -xd * p.y,
            -xd * p.z,
        ];
        for a in 0..7 {
            for b in 0..7 {
                ata[a][b] += row[a] * row[b];
            }
            atb[a] += row[a] * xd;
        }
    }
    let b = solve_spd(&ata, &atb).ok_or(CalibrationError::Singular {
        stage: "radial alignment (eq. 23)",
    })?;
    // Eq. (26): |Ty| = 1 / |(b5, b6, b7)|; eq. (27): sx = |Ty| |(b1, b2, b3)|.
    let b567 = Vector3::new(b[4], b[5], b[6]);
    let ty_abs = 1.0 / b567.norm();
    let sx = ty_abs * Vector3::new(b[0], b[1], b[2]).norm();
    let solve_with = |ty: f64| LinearRows {
        r1: Vector3::new(b[0], b[1], b[2]) * (ty / sx),
        r2: b567 * ty,
        tx: b[3] * ty / sx,
        ty,
        sx,
    };
    Ok(choose_ty_sign(
        world, image, sensor, cx, cy, sx, work, ty_abs, solve_with,
    ))
}

/// Coplanar radial alignment (Tsai 1987, the z = 0 case):
/// `[yd x, yd y, yd, -xd x, -xd y] a = xd` with `a = (r11, r12, Tx, r21, r22) / Ty`.
fn radial_alignment_coplanar(
    world: &[[f64; 3]],
    image: &[[f64; 2]],
    sensor: &Sensor,
    cx: f64,
    cy: f64,
    sx: f64,
    work: &dyn Fn(&[f64; 3]) -> Vector3<f64>,
) -> Result<LinearRows, CalibrationError> {
    let mut ata = [[0.0; 5]; 5];
    let mut atb = [0.0; 5];
    for (w, i) in world.iter().zip(image) {
        let p = work(w);
        let xd = sensor.dpx() * (i[0] - cx) / sx;
        let yd = sensor.dpy() * (i[1] - cy);
        let row = [yd * p.x, yd * p.y, yd, -xd * p.x, -xd * p.y];
        for a in 0..5 {
            for b in 0..5 {
                ata[a][b] += row[a] * row[b];
            }
            atb[a] += row[a] * xd;
        }
    }
    let a = solve_spd(&ata, &atb).ok_or(CalibrationError::Singular {
        stage: "coplanar radial alignment",
    })?;
    let (a1, a2, a3, a4, a5) = (a[0], a[1], a[2], a[3], a[4]);
    let sr = a1 * a1 + a2 * a2 + a4 * a4 + a5 * a5;
    let det = a1 * a5 - a4 * a2;
    let ty2 = if abs(det) > 1e-12 * sr {
        (sr - sqrt((sr * sr - 4.0 * det * det).max(0.0))) / (2.0 * det * det)
    } else {
        // A row or column of the 2x2 is zero: Ty^2 = 1 / (sum of squares of the other).
        let best = [
            a1 * a1 + a2 * a2,
            a4 * a4 + a5 * a5,
            a1 * a1 + a4 * a4,
            a2 * a2 + a5 * a5,
        ]
        .into_iter()
        .fold(0.0f64, f64::max);
        1.0 / best
    };
    let ty_abs = sqrt(ty2);
    let solve_with = |ty: f64| {
        let (r11, r12, r21, r22) = (a1 * ty, a2 * ty, a4 * ty, a5 * ty);
        let r13 = sqrt((1.0 - r11 * r11 - r12 * r12).max(0.0));
        let s = if r11 * r21 + r12 * r22 > 0.0 {
            -1.0
        } else {
            1.0
        };
        let r23 = s * sqrt((1.0 - r21 * r21 - r22 * r22).max(0.0));
        LinearRows {
            r1: Vector3::new(r11, r12, r13),
            r2: Vector3::new(r21, r22, r23),
            tx: a3 * ty,
            ty,
            sx,
        }
    };
    Ok(choose_ty_sign(
        world, image, sensor, cx, cy, sx, work, ty_abs, solve_with,
    ))
}

/// `|Ty| / rms(yc)`: how far the world origin is from the camera's horizontal plane relative to
/// the target's spread across it, from the homogeneous form of the radial alignment constraint,
/// `yd (sx r1 . p + sx Tx) - xd (r2 . p + Ty) = 0`, whose least-squares solution (the smallest
/// eigenvector) stays well defined when `Ty` vanishes. Points are scaled by the target's extent
/// for conditioning; the ratio does not depend on that scale.
fn origin_ratio(
    world: &[[f64; 3]],
    image: &[[f64; 2]],
    sensor: &Sensor,
    cx: f64,
    cy: f64,
    sx: f64,
    variant: Variant,
    extent: f64,
    work: &dyn Fn(&[f64; 3]) -> Vector3<f64>,
) -> f64 {
    let s = 1.0 / extent.max(1e-300);
    let rows = world.iter().zip(image).map(|(w, i)| {
        let p = work(w) * s;
        let xd = sensor.dpx() * (i[0] - cx) / sx;
        let yd = sensor.dpy() * (i[1] - cy);
        (p, xd, yd)
    });
    // v = (sx r1, sx Tx, r2, Ty) / scale: the last four are the camera-y row.
    let (r2, ty) = match variant {
        Variant::NonCoplanar => {
            let mut m = SMatrix::<f64, 8, 8>::zeros();
            for (p, xd, yd) in rows {
                let row = SVector::<f64, 8>::from_column_slice(&[
                    yd * p.x,
                    yd * p.y,
                    yd * p.z,
                    yd,
                    -xd * p.x,
                    -xd * p.y,
                    -xd * p.z,
                    -xd,
                ]);
                m += row * row.transpose();
            }
            let v = smallest_eigenvector(SymmetricEigen::new(m));
            (Vector3::new(v[4], v[5], v[6]), v[7])
        }
        Variant::Coplanar => {
            let mut m = SMatrix::<f64, 6, 6>::zeros();
            for (p, xd, yd) in rows {
                let row = SVector::<f64, 6>::from_column_slice(&[
                    yd * p.x,
                    yd * p.y,
                    yd,
                    -xd * p.x,
                    -xd * p.y,
                    -xd,
                ]);
                m += row * row.transpose();
            }
            let v = smallest_eigenvector(SymmetricEigen::new(m));
            (Vector3::new(v[3], v[4], 0.0), v[5])
        }
    };
    let mut acc = 0.0;
    for w in world {
        acc += sq(r2.dot(&(work(w) * s)) + ty);
    }
    let rms = sqrt(acc / world.len() as f64);
    if rms > 0.0 { abs(ty) / rms } else { 0.0 }
}

fn smallest_eigenvector<const N: usize>(
    e: SymmetricEigen<f64, nalgebra::Const<N>>,
) -> SVector<f64, N> {
    let mut k = 0;
    for i in 1..N {
        if e.eigenvalues[i] < e.eigenvalues[k] {
            k = i;
        }
    }
    e.eigenvectors.column(k).into_owned()
}

/// Sign of `Ty` (eq. 28): with `Ty > 0` assumed, the point imaged farthest from the centre must
/// have camera x, y of the same signs as its image coordinates; otherwise `Ty < 0`.
fn choose_ty_sign(
    world: &[[f64; 3]],
    image: &[[f64; 2]],
    sensor: &Sensor,
    cx: f64,
    cy: f64,
    sx: f64,
    work: &dyn Fn(&[f64; 3]) -> Vector3<f64>,
    ty_abs: f64,
    solve_with: impl Fn(f64) -> LinearRows,
) -> LinearRows {
    let sensor_pt =
        |i: &[f64; 2]| Vector2::new(sensor.dpx() * (i[0] - cx) / sx, sensor.dpy() * (i[1] - cy));
    let far = (0..world.len())
        .max_by(|&a, &b| {
            sensor_pt(&image[a])
                .norm_squared()
                .total_cmp(&sensor_pt(&image[b]).norm_squared())
        })
        .unwrap_or(0);
    let rows = solve_with(ty_abs);
    let p = work(&world[far]);
    let xc = rows.r1.dot(&p) + rows.tx;
    let yc = rows.r2.dot(&p) + rows.ty;
    let d = sensor_pt(&image[far]);
    if xc * d.x + yc * d.y >= 0.0 {
        rows
    } else {
        solve_with(-ty_abs)
    }
}

/// Eq. (30), using both image coordinates: with `kappa1 = 0`,
/// `xc f - Xd Tz = Xd (r3 . p)` and `yc f - Yd Tz = Yd (r3 . p)`.
fn focal_and_depth(
    world: &[[f64; 3]],
    image: &[[f64; 2]],
    sensor: &Sensor,
    cx: f64,
    cy: f64,
    sx: f64,
    rot: &Matrix3<f64>,
    tx: f64,
    ty: f64,
    fixed_f: Option<f64>,
    fixed_tz: Option<f64>,
    work: &dyn Fn(&[f64; 3]) -> Vector3<f64>,
) -> Result<(f64, f64), CalibrationError> {
    let mut ata = [[0.0; 2]; 2];
    let mut atb = [0.0; 2];
    for (w, i) in world.iter().zip(image) {
        let p = work(w);
        let pc = rot * p;
        let xd = sensor.dpx() * (i[0] - cx) / sx;
        let yd = sensor.dpy() * (i[1] - cy);
        for (c, d) in [(pc.x + tx, xd), (pc.y + ty, yd)] {
            let row = [c, -d];
            let rhs = d * pc.z;
            for a in 0..2 {
                for b in 0..2 {
                    ata[a][b] += row[a] * row[b];
                }
                atb[a] += row[a] * rhs;
            }
        }
    }
    let singular = CalibrationError::Singular {
        stage: "focal length and depth (eq. 30)",
    };
    match (fixed_f, fixed_tz) {
        (Some(f), Some(tz)) => Ok((f, tz)),
        (Some(f), None) => {
            // minimise |A [f, tz] - b| over tz alone
            if !(ata[1][1] > 0.0) {
                return Err(singular);
            }
            Ok((f, (atb[1] - ata[1][0] * f) / ata[1][1]))
        }
        (None, Some(tz)) => {
            if !(ata[0][0] > 0.0) {
                return Err(singular);
            }
            Ok(((atb[0] - ata[0][1] * tz) / ata[0][0], tz))
        }
        (None, None) => {
            let x = solve_spd(&ata, &atb).ok_or(singular)?;
            Ok((x[0], x[1]))
        }
    }
}

struct Normal {
    h: [[f64; N_PARAMS]; N_PARAMS],
    g: [f64; N_PARAMS],
    cost: f64,
}

/// The projection of one world point and its derivatives: `rows`, the two rows of the
/// Jacobian of the pixel with respect to the solver's 11 parameters (in their order), and
/// `world`, the Jacobian with respect to the world point (how a survey error moves the pixel).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointJacobian {
    /// The projected pixel.
    pub pixel: Vector2<f64>,
    /// d pixel / d parameters, one row per pixel coordinate.
    pub rows: [[f64; N_PARAMS]; 2],
    /// d pixel / d world point (px/mm).
    pub world: nalgebra::Matrix2x3<f64>,
}

/// [`PointJacobian`] of `cam` at world point `w`.
#[inline]
pub fn point_jacobian(cam: &Camera, w: &[f64; 3]) -> Result<PointJacobian, CameraError> {
    let pw = Vector3::from(*w);
    let rp = cam.rotation * pw;
    let pj = cam.project_with_jacobian(&(rp + cam.translation))?;
    // d Pc / d w = -[R Pw x] for the left perturbation exp([w x]) R.
    let drot = pj.d_camera_point * (-skew(&rp));
    let dpc = &pj.d_camera_point;
    let row = |k: usize, unit_cx: f64, unit_cy: f64| -> [f64; N_PARAMS] {
        [
            drot[(k, 0)],
            drot[(k, 1)],
            drot[(k, 2)],
            dpc[(k, 0)],
            dpc[(k, 1)],
            dpc[(k, 2)],
            pj.d_f[k],
            pj.d_kappa1[k],
            unit_cx,
            unit_cy,
            pj.d_sx[k],
        ]
    };
    Ok(PointJacobian {
        pixel: pj.pixel,
        rows: [row(0, 1.0, 0.0), row(1, 0.0, 1.0)],
        world: pj.d_camera_point * cam.rotation,
    })
}

/// Accumulates `J^T W J`, `J^T W r` and the cost over the kept points; `None` if a point cannot
/// be projected.
fn accumulate(
    cam: &Camera,
    world: &[[f64; 3]],
    image: &[[f64; 2]],
    robust: Option<RobustLoss>,
    keep: &dyn Fn(&[f64; 3], &[f64; 2]) -> bool,
) -> Option<Normal> {
    let mut n = Normal {
        h: [[0.0; N_PARAMS]; N_PARAMS],
        g: [0.0; N_PARAMS],
        cost: 0.0,
    };
    for (w, i) in world.iter().zip(image) {
        if !keep(w, i) {
            continue;
        }
        let pj = point_jacobian(cam, w).ok()?;
        let r = pj.pixel - Vector2::from(*i);
        let (rho, weight) = match robust {
            None => (r.norm_squared(), 1.0),
            Some(l) => l.rho_weight(r.norm_squared()),
        };
        let (j0, j1) = (pj.rows[0], pj.rows[1]);
        // The upper triangle only (this loop is most of a calibration's time); mirrored below.
        for a in 0..N_PARAMS {
            for b in a..N_PARAMS {
                n.h[a][b] += (j0[a] * j0[b] + j1[a] * j1[b]) * weight;
            }
            n.g[a] += (j0[a] * r.x + j1[a] * r.y) * weight;
        }
        n.cost += rho;
    }
    for a in 0..N_PARAMS {
        for b in 0..a {
            n.h[a][b] = n.h[b][a];
        }
    }
    if n.cost.is_finite() { Some(n) } else { None }
}

/// The cost alone (the derivative test's finite differences).
#[cfg(test)]
fn cost_only(
    cam: &Camera,
    world: &[[f64; 3]],
    image: &[[f64; 2]],
    robust: Option<RobustLoss>,
    keep: &dyn Fn(&[f64; 3], &[f64; 2]) -> bool,
) -> Option<f64> {
    let mut cost = 0.0;
    for (w, i) in world.iter().zip(image) {
        if !keep(w, i) {
            continue;
        }
        let p = cam.project(&Vector3::from(*w)).ok()?;
        let r2 = (p - Vector2::from(*i)).norm_squared();
        cost += match robust {
            None => r2,
            Some(l) => l.rho_weight(r2).0,
        };
    }
    if cost.is_finite() { Some(cost) } else { None }
}

/// The information matrix with fixed rows and columns replaced by the identity, so that the
/// fixed parameters get zero steps and the free block is solved on its own.
fn restrict(h: &[[f64; N_PARAMS]; N_PARAMS], free: ParamSet) -> [[f64; N_PARAMS]; N_PARAMS] {
    let mut a = *h;
    for i in 0..N_PARAMS {
        for j in 0..N_PARAMS {
            if !free.contains_index(i) || !free.contains_index(j) {
                a[i][j] = if i == j { 1.0 } else { 0.0 };
            }
        }
    }
    a
}

/// The camera moved by `d` in the solver's 11 coordinates (the coordinates of
/// [`TsaiCalibration::covariance`]): the rotation by `exp([d0..d2 x])` on the left, the rest added.
pub fn perturbed_camera(cam: &Camera, d: &[f64; N_PARAMS]) -> Camera {
    let mut c = *cam;
    c.rotation = exp_so3(&Vector3::new(d[0], d[1], d[2])) * cam.rotation;
    c.translation += Vector3::new(d[3], d[4], d[5]);
    c.f += d[6];
    c.kappa1 += d[7];
    c.cx += d[8];
    c.cy += d[9];
    c.sx += d[10];
    c
}

/// The move from `from` to `to` in the solver's 11 coordinates, the inverse of
/// [`perturbed_camera`]: `perturbed_camera(from, &camera_offset(from, to))` is `to` (to first
/// order in the rotation). A calibration's error against a true camera is
/// `camera_offset(truth, estimate)`.
pub fn camera_offset(from: &Camera, to: &Camera) -> [f64; N_PARAMS] {
    let w = crate::rotation::log_so3(&(to.rotation * from.rotation.transpose()));
    let t = to.translation - from.translation;
    [
        w.x,
        w.y,
        w.z,
        t.x,
        t.y,
        t.z,
        to.f - from.f,
        to.kappa1 - from.kappa1,
        to.cx - from.cx,
        to.cy - from.cy,
        to.sx - from.sx,
    ]
}

/// Levenberg-Marquardt with Marquardt's diagonal damping.
fn refine(
    start: Camera,
    world: &[[f64; 3]],
    image: &[[f64; 2]],
    free: ParamSet,
    robust: Option<RobustLoss>,
    max_iterations: u32,
    keep: &dyn Fn(&[f64; 3], &[f64; 2]) -> bool,
) -> Result<(Camera, u32), CalibrationError> {
    let mut cam = start;
    // Marquardt's multiplicative damping, eased fivefold after an accepted step.
    let mut damping = Damping {
        ease: 0.2,
        max_trials: 30,
        ..Damping::new(1e-4, 1e-12)
    };
    let mut small_steps = 0;
    let n_used = world
        .iter()
        .zip(image)
        .filter(|(w, i)| keep(w, i))
        .count()
        .max(1);
    let rms = |cost: f64| sqrt(cost / n_used as f64);
    let mut normal =
        accumulate(&cam, world, image, robust, keep).ok_or(CalibrationError::Singular {
            stage: "refinement (points cannot be projected at the initial values)",
        })?;
    for it in 1..=max_iterations {
        let h = restrict(&normal.h, free);
        let mut g = [0.0; N_PARAMS];
        for i in 0..N_PARAMS {
            g[i] = if free.contains_index(i) {
                -normal.g[i]
            } else {
                0.0
            };
        }
        let accepted = damping.try_steps(|lambda| {
            let mut a = h;
            for i in 0..N_PARAMS {
                if free.contains_index(i) {
                    a[i][i] *= 1.0 + lambda;
                }
            }
            let step = solve_spd(&a, &g)?;
            let cand = perturbed_camera(&cam, &step);
            // The trial's normal equations along with its cost: one pass over the points, and
            // an accepted step (most of them) needs no second one.
            accumulate(&cand, world, image, robust, keep)
                .filter(|next| next.cost <= normal.cost)
                .map(|next| (cand, next, step))
        });
        let Some((cand, next, step)) = accepted else {
            // No step decreases the cost even when tiny: we are at the minimum to within
            // rounding.
            return Ok((cam, it));
        };
        let new_cost = next.cost;
        let decrease = normal.cost - new_cost;
        // Relative step in each parameter's natural scale (diagonal of the information).
        let mut step_norm = 0.0;
        for i in 0..N_PARAMS {
            if free.contains_index(i) {
                step_norm += step[i] * step[i] * normal.h[i][i];
            }
        }
        cam = cand;
        normal = next;
        // Converged when the cost stops falling (a relative decrease of 1e-10 moves the
        // parameters by ~1e-4 of their standard deviations) or the step is negligible.
        let tiny = decrease <= 1e-10 * new_cost || step_norm <= 1e-16 * new_cost;
        let exact = new_cost < 1e-20 * n_used as f64;
        if tiny || exact {
            small_steps += 1;
            if small_steps >= 2 {
                return Ok((cam, it));
            }
        } else {
            small_steps = 0;
        }
    }
    Err(CalibrationError::NotConverged {
        iterations: max_iterations,
        rms_px: rms(normal.cost),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn param_names_round_trip() {
        for p in Param::ALL {
            assert_eq!(Param::from_name(p.name()), Some(p));
        }
        assert_eq!(Param::from_name("CX"), Some(Param::Cx));
        assert_eq!(Param::from_name("focal"), None);
        let s = ParamSet::EMPTY.with(Param::Rotation).with(Param::Cy);
        assert!(s.contains(Param::Rotation) && s.contains(Param::Cy) && !s.contains(Param::Cx));
        assert_eq!(s.count(), 4);
        assert_eq!(s.complement().count(), 7);
    }
}

#[cfg(test)]
mod gradient_tests {
    use super::*;
    use crate::rotation::rotation_from_tsai_euler;

    #[test]
    fn gradient_matches_finite_differences() {
        let sensor = Sensor {
            ncx: 576.0,
            nfx: 576.0,
            dx: 0.023,
            dy: 0.023,
            width: 576,
            height: 384,
        };
        let cam = Camera {
            sensor,
            f: 16.0,
            kappa1: -3e-4,
            cx: 280.0,
            cy: 190.0,
            sx: 1.001,
            rotation: rotation_from_tsai_euler(0.5, 0.2, 1.0),
            translation: Vector3::new(-60.0, -30.0, 760.0),
        };
        let mut world = [[0.0; 3]; 20];
        let mut image = [[0.0; 2]; 20];
        for k in 0..20 {
            let (x, y) = ((k % 5) as f64 * 40.0, (k / 5) as f64 * 40.0);
            world[k] = [x, y, (k % 3) as f64 * 10.0];
            let p = cam.project(&Vector3::from(world[k])).unwrap();
            image[k] = [
                p.x + 0.3 * ((k * 7 % 5) as f64 - 2.0),
                p.y - 0.2 * ((k * 3 % 4) as f64 - 1.5),
            ];
        }
        let all = |_: &[f64; 3], _: &[f64; 2]| true;
        let n = accumulate(&cam, &world, &image, None, &all).unwrap();
        let steps = [
            1e-7, 1e-7, 1e-7, 1e-5, 1e-5, 1e-4, 1e-6, 1e-10, 1e-5, 1e-5, 1e-8,
        ];
        for i in 0..N_PARAMS {
            let mut d = [0.0; N_PARAMS];
            d[i] = steps[i];
            let cp = cost_only(&perturbed_camera(&cam, &d), &world, &image, None, &all).unwrap();
            d[i] = -steps[i];
            let cm = cost_only(&perturbed_camera(&cam, &d), &world, &image, None, &all).unwrap();
            let fd = (cp - cm) / (2.0 * steps[i]) * 0.5;
            assert!(
                (fd - n.g[i]).abs() <= 1e-5 * n.g[i].abs().max(1e-3),
                "param {i}: fd {fd} vs {}",
                n.g[i]
            );
        }
    }
}
