//! The model's attitude and position from the four laser spots (paper section 2; the error
//! analysis of section 4).
//!
//! # Frames and conventions
//!
//! - {W} ground: z up, x perpendicular to the screens from screen 1 towards screen 2, y forward
//!   (right-handed). {D} body: the beams lie in planes perpendicular to z_d, x_d roughly towards
//!   screen 2, z_d up, y_d forward. Lengths in mm, angles in radians.
//! - `B = D_B_W(yaw psi, pitch theta, roll gamma)` is the world-to-body matrix of eq. (2)
//!   (`D v = B W v`), built exactly as eq. (2) prints it (the paper writes phi for psi). As a
//!   product of elementary rotations `B^T = Rz(psi) Rx(theta) Ry(-gamma)`: yaw about z_w, pitch
//!   about x_d, roll about y_d (positive roll raises x_d towards z_w).
//! - Unit beam directions: `D l1 = [cos a, sin a, 0]`, `D l2 = [cos b, sin b, 0]`, in the world
//!   `W l_i = B^T D l_i` (eqs. 4, 5). Beam A is beam 1, beam B is beam 2.
//! - Spots are always ordered `[A1, A2, B1, B2]`, with `W L1 = A2 - A1` and `W L2 = B2 - B1`
//!   pointing along the beams (along +x_w for a level model). The paper's eq. (34) writes the
//!   opposite sign for `W l13`; this module follows the definition.
//! - Small rotations (covariances, Jacobians) are rotation vectors `delta` in {W}:
//!   `B^T <- exp([delta x]) B^T`, i.e. the model turns by `delta` as seen from the ground.
//!   The same rotation in body coordinates is `eps = B delta` (`B <- exp(-[eps x]) B`), the
//!   sense in which a gyro measures (`[w x] = -dB/dt B^T`).
//! - Quaternions are Hamilton quaternions stored scalar first, `[w, x, y, z]`, and represent
//!   `B` itself: they rotate world coordinates into body coordinates,
//!   `D v = q (W v) q*`. Their conjugate is the body-to-world orientation.
//! - The body origin is where the common perpendicular of the two beams meets beam B; beam A
//!   passes through `o + h z_d`, `h` the beams' separation along z_d (signed, mm).
//!
//! # Estimators
//!
//! [`Method::Optimal`] (the default) is the maximum-likelihood rotation given the four spots and
//! their covariances. With the beams' transverse offsets free, the differences
//! `L_i = second - first` with covariance `C_i = S_first + S_second` are sufficient for the
//! rotation: minimising over a spot pair's common offset turns the two spot residuals into the
//! one residual `L_i - lambda_i l_i(B)` weighted by `C_i^-1`. The solver minimises
//! `sum_i (L_i - lambda_i l_i)^T C_i^-1 (L_i - lambda_i l_i)` over the rotation (3 dof, Gauss-Newton
//! on SO(3) with the perturbation above) and the lengths `lambda_i > 0`, starting from TRIAD on the
//! two unit directions. Its covariance is the inverse information after eliminating the lengths.
//!
//! [`Method::Paper`] is the paper's closed form, eqs. (9), (11) and (6). It uses three matrix
//! elements only, and its asin restricts it to `|yaw|, |roll| < 90 deg`; it is kept for
//! comparison, with its covariance by first-order propagation of the same equations.
//!
//! The position follows from a weighted linear least-squares fit of the line model to the twelve
//! spot coordinates given the rotation ([`estimate_position`]); its covariance includes the
//! rotation's uncertainty.
//!
//! Nothing here allocates: every per-frame function works on fixed-size matrices, and the batch
//! function [`estimate_poses`] writes into a slice the caller provides.

// math's SPD solves kept: a per-frame hot path, and nalgebra's round and refuse differently.
use crate::math::{abs, asin, atan2, cos, invert_spd, sin, solve_spd, sq, sqrt};
use crate::rotation::{exp_so3, skew};
use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

/// Names of the four spots, in the order used by every array in this module.
pub const SPOT_NAMES: [&str; 4] = ["A1", "A2", "B1", "B2"];

/// Names of the two beams (beam A = beam 1, beam B = beam 2).
pub const BEAM_NAMES: [&str; 2] = ["A", "B"];

// The attitude's parameterisations (eq. 2's Euler angles, quaternions, other tools' Euler
// sequences) live with the other rotation code; their old paths here stay valid.
pub use crate::rotation::euler::{
    EulerConvention, GIMBAL_LOCK_COS, aerospace_zyx_to_matrix, euler_jacobian, euler_to_matrix,
    intrinsic_xyz_to_matrix, matrix_to_aerospace_zyx, matrix_to_euler, matrix_to_intrinsic_xyz,
    rotation_vector_jacobian,
};
pub use crate::rotation::quaternion::{
    euler_to_quaternion, matrix_to_quaternion, quaternion_to_euler, quaternion_to_matrix,
};

/// Largest accepted spot coordinate (mm): 1000 km, far beyond any rig, but small enough that
/// the solvers cannot overflow.
pub const MAX_COORDINATE_MM: f64 = 1e9;

/// Default limit on the fit's chi-square (1 degree of freedom): 100 is a 10-sigma misfit.
pub const DEFAULT_MAX_CHI2: f64 = 100.0;

/// A beam's spots must be at least this many standard deviations apart
/// (`|L_i| > MIN_SPOT_SEPARATION_SIGMAS * sqrt(trace C_i)`): closer, the beam's direction is
/// undefined to about 0.1 rad or worse.
pub const MIN_SPOT_SEPARATION_SIGMAS: f64 = 10.0;

/// Why an attitude or position could not be computed; each message says what to do.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum AttitudeError {
    /// A beam angle is NaN or infinite.
    #[error(
        "beam angles alpha = {alpha} rad, beta = {beta} rad are not finite; give the beams' \
         angles from x_d in radians"
    )]
    InvalidGeometry {
        /// Angle of beam A from x_d (rad).
        alpha: f64,
        /// Angle of beam B from x_d (rad).
        beta: f64,
    },
    /// `sin(alpha - beta)` is (nearly) zero: parallel beams do not fix the rotation about them.
    #[error(
        "the beams are parallel in the body (alpha = {alpha} rad, beta = {beta} rad): the \
         attitude is undefined; mount the beams at different angles (the paper uses +-5 deg)"
    )]
    ParallelBeams {
        /// Angle of beam A from x_d (rad).
        alpha: f64,
        /// Angle of beam B from x_d (rad).
        beta: f64,
    },
    /// A spot coordinate is NaN or infinite.
    #[error("spot {spot} has a non-finite coordinate (NaN or infinity); fix or drop this frame")]
    NonFiniteSpot {
        /// Name of the spot (`A1`, `A2`, `B1`, `B2`).
        spot: &'static str,
    },
    /// A spot lies absurdly far from the world origin (beyond [`MAX_COORDINATE_MM`]).
    #[error(
        "spot {spot} has a coordinate of {value} mm, beyond +-{limit_mm} mm: spot coordinates \
         are in mm in the ground frame; check the units and the triangulation"
    )]
    SpotOutOfRange {
        /// Name of the spot.
        spot: &'static str,
        /// The offending coordinate (mm).
        value: f64,
        /// The limit (mm).
        limit_mm: f64,
    },
    /// The computation overflowed or produced NaN although the input passed validation.
    #[error(
        "the {what} computation produced a non-finite value: the input's scales are extreme \
         (check the spots' covariances and units)"
    )]
    NonFiniteResult {
        /// `"attitude"` or `"position"`.
        what: &'static str,
    },
    /// A spot covariance is not finite, not symmetric or not positive definite.
    #[error(
        "the covariance of spot {spot} is unusable ({reason}); give a finite, symmetric, \
         positive-definite 3x3 matrix in mm^2"
    )]
    InvalidCovariance {
        /// Name of the spot.
        spot: &'static str,
        /// What is wrong.
        reason: &'static str,
    },
    /// A beam's two spots are too close for its direction to be defined.
    #[error(
        "the spots of beam {beam} are only {separation_mm} mm apart ({sigmas} standard \
         deviations): the beam's direction is undefined; check the spot assignment"
    )]
    CoincidentSpots {
        /// Name of the beam (`A` or `B`).
        beam: &'static str,
        /// Distance between the spots (mm).
        separation_mm: f64,
        /// The same in standard deviations of the difference.
        sigmas: f64,
    },
    /// The two measured beam directions are (anti)parallel, so the rotation about them is free.
    #[error(
        "the measured beams are parallel (angle {angle_rad} rad between them): the attitude \
         is undefined; check that the spots of beam A and beam B are not the same spots"
    )]
    MeasuredBeamsParallel {
        /// Angle between the measured directions (rad).
        angle_rad: f64,
    },
    /// The fitted beam length is not positive: the beam points against its spot order.
    #[error(
        "beam {beam} points from its second spot to its first: the spots are given in the \
         wrong order; give [A1, A2, B1, B2] with A2 - A1 and B2 - B1 along the beams"
    )]
    NegativeBeamLength {
        /// Name of the beam.
        beam: &'static str,
    },
    /// The spots do not fit two beams at the configured angle.
    #[error(
        "the spots do not fit two beams at alpha - beta (chi-square {chi2:.3e} > {limit:.3e}): \
         check the beam angles, the spot labels and the covariances"
    )]
    InconsistentSpots {
        /// Chi-square of the fit (1 degree of freedom).
        chi2: f64,
        /// The configured limit.
        limit: f64,
    },
    /// The paper's closed form is outside its domain (the argument of an asin leaves [-1, 1]).
    #[error(
        "the paper's closed form is undefined here: {quantity} = {value} is outside (-1, 1) \
         (eq. 6 needs |yaw|, |roll| < 90 deg and |pitch| < 90 deg); use Method::Optimal"
    )]
    PaperDomain {
        /// Which quantity.
        quantity: &'static str,
        /// Its value.
        value: f64,
    },
    /// Gauss-Newton did not converge.
    #[error(
        "the attitude solver did not converge in {iterations} iterations (last step \
         {last_step} rad); raise max_iterations or check the data"
    )]
    NotConverged {
        /// Iterations taken.
        iterations: u32,
        /// Norm of the last rotation step (rad).
        last_step: f64,
    },
    /// The information matrix is singular to working precision.
    #[error(
        "the {what} information matrix is singular: the data do not determine it; check the \
         covariances and the geometry"
    )]
    SingularInformation {
        /// `"rotation"` or `"position"`.
        what: &'static str,
    },
    /// An option is out of range.
    #[error("option `{field}` is invalid: {reason}")]
    InvalidOption {
        /// Name of the option.
        field: &'static str,
        /// What is wrong.
        reason: &'static str,
    },
    /// A quaternion is zero or not finite.
    #[error(
        "the quaternion has norm {norm}; give a finite, non-zero [w, x, y, z] (it is normalised)"
    )]
    InvalidQuaternion {
        /// Its norm.
        norm: f64,
    },
    /// A beam is (nearly) parallel to the screens and never meets them.
    #[error(
        "beam {beam} is parallel to the screens (x component {x_component} of its direction): \
         it makes no spots; keep the attitude within the rig's range"
    )]
    BeamParallelToScreens {
        /// Name of the beam.
        beam: &'static str,
        /// The x component of its world direction.
        x_component: f64,
    },
    /// Batch input and output slices differ in length.
    #[error("{frames} frames but {outputs} output slots: give one output slot per frame")]
    LengthMismatch {
        /// Number of frames.
        frames: usize,
        /// Number of output slots.
        outputs: usize,
    },
}

// ---------------------------------------------------------------------------------------------
// Rig geometry, data and options
// ---------------------------------------------------------------------------------------------

/// The beams' directions in the body frame: angles from x_d in the x_d-y_d plane (radians).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BeamGeometry {
    /// Angle of beam A (beam 1) from x_d (rad): `D l1 = [cos alpha, sin alpha, 0]`.
    pub alpha: f64,
    /// Angle of beam B (beam 2) from x_d (rad): `D l2 = [cos beta, sin beta, 0]`.
    pub beta: f64,
}

impl Default for BeamGeometry {
    fn default() -> Self {
        Self::paper()
    }
}

impl BeamGeometry {
    /// A validated geometry.
    pub fn new(alpha: f64, beta: f64) -> Result<Self, AttitudeError> {
        let g = BeamGeometry { alpha, beta };
        g.validate()?;
        Ok(g)
    }

    /// The paper's rig: alpha = 5 deg, beta = -5 deg.
    pub fn paper() -> Self {
        let d = core::f64::consts::PI / 180.0;
        BeamGeometry {
            alpha: 5.0 * d,
            beta: -5.0 * d,
        }
    }

    /// Checks the angles are finite and the beams not parallel (`|sin(alpha - beta)| > 1e-6`).
    pub fn validate(&self) -> Result<(), AttitudeError> {
        let (alpha, beta) = (self.alpha, self.beta);
        if !alpha.is_finite() || !beta.is_finite() {
            return Err(AttitudeError::InvalidGeometry { alpha, beta });
        }
        // Eqs. (9) and (11) divide by sin(alpha - beta); so, implicitly, does every estimator.
        if !(abs(sin(alpha - beta)) > 1e-6) {
            return Err(AttitudeError::ParallelBeams { alpha, beta });
        }
        Ok(())
    }

    /// Unit beam directions in the body frame, `[D l1, D l2]`.
    pub fn body_directions(&self) -> [Vector3<f64>; 2] {
        [
            Vector3::new(cos(self.alpha), sin(self.alpha), 0.0),
            Vector3::new(cos(self.beta), sin(self.beta), 0.0),
        ]
    }
}

/// One frame of measurements: the four spots in the world frame (mm) and their covariances
/// (mm^2), ordered `[A1, A2, B1, B2]`. Spots are assumed independent of one another.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SpotFrame {
    /// Spot positions in {W} (mm), `[A1, A2, B1, B2]`.
    pub spots: [Vector3<f64>; 4],
    /// Their 3x3 covariances (mm^2).
    pub covariances: [Matrix3<f64>; 4],
}

impl SpotFrame {
    /// A frame with the given spots and covariances.
    pub fn new(spots: [Vector3<f64>; 4], covariances: [Matrix3<f64>; 4]) -> Self {
        SpotFrame { spots, covariances }
    }

    /// A frame whose spots all have isotropic noise of standard deviation `sigma_mm` per
    /// coordinate.
    pub fn isotropic(spots: [Vector3<f64>; 4], sigma_mm: f64) -> Self {
        let c = Matrix3::identity() * sq(sigma_mm);
        SpotFrame {
            spots,
            covariances: [c; 4],
        }
    }

    /// The beam vectors `[W L1, W L2] = [A2 - A1, B2 - B1]` (mm).
    pub fn beam_vectors(&self) -> [Vector3<f64>; 2] {
        [self.spots[1] - self.spots[0], self.spots[3] - self.spots[2]]
    }

    /// Checks the spots and covariances (finite spots, finite symmetric positive-definite
    /// covariances, each beam's spots well apart).
    pub fn validate(&self) -> Result<(), AttitudeError> {
        prepare(self).map(|_| ())
    }
}

/// Which attitude estimator to use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum Method {
    /// Maximum likelihood from the two spot differences and their covariances (Gauss-Newton on
    /// the rotation group); reaches the Cramer-Rao bound.
    #[default]
    Optimal,
    /// The paper's closed form, eqs. (9), (11), (6). Only for `|yaw|, |roll| < 90 deg`;
    /// statistically inefficient away from the level attitude.
    Paper,
}

/// Options of [`estimate_attitude`], [`estimate_pose`] and [`estimate_poses`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AttitudeOptions {
    /// The beams' angles in the body.
    pub geometry: BeamGeometry,
    /// The estimator.
    pub method: Method,
    /// The beams' separation `h` along z_d (mm, signed: beam A passes through `o + h z_d`), a
    /// rig constant. `None`: estimated per frame.
    pub separation_mm: Option<f64>,
    /// Most Gauss-Newton iterations (typically 2 to 4 are needed).
    pub max_iterations: u32,
    /// Convergence: the rotation step (rad) below which the solver stops.
    pub step_tolerance: f64,
    /// Largest accepted chi-square of the optimal attitude fit (1 degree of freedom); larger
    /// means the spots do not fit two beams at `alpha - beta`. `f64::INFINITY` disables the
    /// check. Not applied to [`Method::Paper`], whose chi-square includes its own excess error.
    /// Note that swapping beam A's spots with beam B's is undetectable from the directions
    /// alone (a half turn about the beams' bisector maps one labelling onto the other): it
    /// yields a valid, wrong attitude.
    pub max_chi2: f64,
}

impl Default for AttitudeOptions {
    fn default() -> Self {
        AttitudeOptions {
            geometry: BeamGeometry::paper(),
            method: Method::Optimal,
            separation_mm: None,
            max_iterations: 50,
            step_tolerance: 1e-12,
            max_chi2: DEFAULT_MAX_CHI2,
        }
    }
}

impl AttitudeOptions {
    /// Checks the options.
    pub fn validate(&self) -> Result<(), AttitudeError> {
        self.geometry.validate()?;
        if self.max_iterations == 0 {
            return Err(AttitudeError::InvalidOption {
                field: "max_iterations",
                reason: "must be at least 1",
            });
        }
        if !(self.step_tolerance > 0.0 && self.step_tolerance.is_finite()) {
            return Err(AttitudeError::InvalidOption {
                field: "step_tolerance",
                reason: "must be finite and positive (radians)",
            });
        }
        if !(self.max_chi2 > 0.0) {
            return Err(AttitudeError::InvalidOption {
                field: "max_chi2",
                reason: "must be positive (use f64::INFINITY to disable the check)",
            });
        }
        if let Some(h) = self.separation_mm
            && !h.is_finite()
        {
            return Err(AttitudeError::InvalidOption {
                field: "separation_mm",
                reason: "must be finite (mm), or None to estimate it",
            });
        }
        Ok(())
    }
}

/// An attitude estimate with its uncertainty.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AttitudeEstimate {
    /// The estimator that produced it.
    pub method: Method,
    /// Yaw psi (rad).
    pub yaw: f64,
    /// Pitch theta (rad).
    pub pitch: f64,
    /// Roll gamma (rad).
    pub roll: f64,
    /// World-to-body matrix `B` (eq. 2).
    pub matrix: Matrix3<f64>,
    /// Covariance of `(yaw, pitch, roll)` (rad^2); `None` at gimbal lock.
    pub euler_covariance: Option<Matrix3<f64>>,
    /// Covariance of the world-frame rotation vector `delta` (`B^T <- exp([delta x]) B^T`),
    /// rad^2. Defined at every attitude.
    pub rotation_covariance: Matrix3<f64>,
    /// First-order derivative of `delta` with respect to the twelve spot coordinates
    /// `[A1 x, A1 y, A1 z, A2 x, ..., B2 z]` (rad/mm). Used to propagate the rotation's error
    /// into the position.
    pub rotation_sensitivity: SMatrix<f64, 3, 12>,
    /// Fitted lengths `lambda_i` of `L_i` along the beams (mm), `[A, B]`.
    pub beam_lengths: [f64; 2],
    /// Chi-square of the attitude fit: `sum_i r_i^T C_i^-1 r_i` with `r_i = L_i - lambda_i l_i`
    /// at the estimated rotation and the best lengths (1 degree of freedom for the optimal
    /// estimator; for the paper's closed form it also contains that estimator's excess error).
    pub chi2: f64,
    /// Gauss-Newton iterations (0 for the paper's closed form).
    pub iterations: u32,
    /// Norm of the last rotation step (rad; 0 for the paper's closed form).
    pub last_step: f64,
}

impl AttitudeEstimate {
    /// `[yaw, pitch, roll]` (rad).
    pub fn angles(&self) -> [f64; 3] {
        [self.yaw, self.pitch, self.roll]
    }
    /// Standard deviations of `[yaw, pitch, roll]` (rad); `None` at gimbal lock.
    pub fn std(&self) -> Option<[f64; 3]> {
        self.euler_covariance
            .map(|c| [sqrt(c[(0, 0)]), sqrt(c[(1, 1)]), sqrt(c[(2, 2)])])
    }
    /// Covariance of the same small rotation in body coordinates, `eps = B delta` (rad^2), the
    /// frame a gyro measures in.
    pub fn rotation_covariance_body(&self) -> Matrix3<f64> {
        self.matrix * self.rotation_covariance * self.matrix.transpose()
    }
    /// World-to-body quaternion `[w, x, y, z]`.
    pub fn quaternion(&self) -> [f64; 4] {
        matrix_to_quaternion(&self.matrix)
    }
}

/// The model's position, given its attitude.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PositionEstimate {
    /// Body origin `o` in {W} (mm): the foot on beam B of the beams' common perpendicular.
    pub origin: Vector3<f64>,
    /// Covariance of `origin` (mm^2), including the attitude's uncertainty.
    pub origin_covariance: Matrix3<f64>,
    /// Cross-covariance `E[d_origin delta^T]` of the origin with the attitude's world-frame
    /// rotation vector (mm rad; see [`AttitudeEstimate::rotation_covariance`]): both come from
    /// the same spots, so they are correlated. With it the 6x6 pose covariance is complete.
    pub origin_rotation_covariance: Matrix3<f64>,
    /// Beam separation `h` along z_d (mm), given or estimated.
    pub separation: f64,
    /// Variance of `separation` (mm^2) when it was estimated; `None` when it was given.
    pub separation_variance: Option<f64>,
    /// Each spot's parameter along its beam (mm), `[A1, A2, B1, B2]`:
    /// `A_k = o + h z_d + t lA`, `B_k = o + t lB`.
    pub spot_parameters: [f64; 4],
    /// Chi-square of the twelve-coordinate fit at the attitude used (1 degree of freedom with
    /// `h` estimated, 2 with `h` given, when the attitude is the optimal estimate).
    pub chi2: f64,
}

/// Attitude and position of the model in one frame.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Pose {
    /// The attitude.
    pub attitude: AttitudeEstimate,
    /// The position.
    pub position: PositionEstimate,
}

impl Pose {
    /// A body-frame point (mm) in world coordinates: `W p = o + B^T D p`.
    pub fn body_to_world(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.position.origin + self.attitude.matrix.transpose() * p
    }
    /// A world point (mm) in body coordinates: `D p = B (W p - o)`.
    pub fn world_to_body(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.attitude.matrix * (p - self.position.origin)
    }
}

// ---------------------------------------------------------------------------------------------
// Simulation
// ---------------------------------------------------------------------------------------------

/// Noise-free spots `[A1, A2, B1, B2]` of a model with world-to-body matrix `b`, origin
/// `origin` (mm) and beam separation `separation_mm`, between screens at `x = -half_distance_mm`
/// (screen 1) and `x = +half_distance_mm` (screen 2). Beam B passes through `origin`, beam A
/// through `origin + h z_d`. Each beam's first spot is the one with the smaller parameter
/// along the beam, so `A2 - A1` and `B2 - B1` point along the beams (for a level model A1 is on
/// screen 1).
pub fn screen_spots(
    b: &Matrix3<f64>,
    origin: &Vector3<f64>,
    separation_mm: f64,
    geometry: &BeamGeometry,
    half_distance_mm: f64,
) -> Result<[Vector3<f64>; 4], AttitudeError> {
    geometry.validate()?;
    let bt = b.transpose();
    let d = geometry.body_directions();
    let zd: Vector3<f64> = bt.column(2).into();
    let points = [origin + zd * separation_mm, *origin];
    let mut out = [Vector3::zeros(); 4];
    for i in 0..2 {
        let l = bt * d[i];
        if !(abs(l.x) > 1e-9) {
            return Err(AttitudeError::BeamParallelToScreens {
                beam: BEAM_NAMES[i],
                x_component: l.x,
            });
        }
        let p = points[i];
        let t1 = (-half_distance_mm - p.x) / l.x;
        let t2 = (half_distance_mm - p.x) / l.x;
        let (ta, tb) = if t1 < t2 { (t1, t2) } else { (t2, t1) };
        out[2 * i] = p + l * ta;
        out[2 * i + 1] = p + l * tb;
    }
    Ok(out)
}

// ---------------------------------------------------------------------------------------------
// Estimation
// ---------------------------------------------------------------------------------------------

/// Validated data of one frame.
struct Prepared {
    spots: [Vector3<f64>; 4],
    sigma: [Matrix3<f64>; 4],
    spot_w: [Matrix3<f64>; 4],
    /// `L_i`.
    l: [Vector3<f64>; 2],
    /// `C_i^-1`.
    w: [Matrix3<f64>; 2],
}

fn arr<const N: usize>(m: &SMatrix<f64, N, N>) -> [[f64; N]; N] {
    let mut a = [[0.0; N]; N];
    for i in 0..N {
        for j in 0..N {
            a[i][j] = m[(i, j)];
        }
    }
    a
}

fn mat<const N: usize>(a: &[[f64; N]; N]) -> SMatrix<f64, N, N> {
    SMatrix::from_fn(|i, j| a[i][j])
}

fn symmetrise<const N: usize>(m: &SMatrix<f64, N, N>) -> SMatrix<f64, N, N> {
    (m + m.transpose()) * 0.5
}

fn check_covariance(s: &Matrix3<f64>, spot: &'static str) -> Result<Matrix3<f64>, AttitudeError> {
    if s.iter().any(|v| !v.is_finite()) {
        return Err(AttitudeError::InvalidCovariance {
            spot,
            reason: "not finite",
        });
    }
    for i in 0..3 {
        for j in 0..i {
            if abs(s[(i, j)] - s[(j, i)]) > 1e-9 * (abs(s[(i, i)]) + abs(s[(j, j)])) {
                return Err(AttitudeError::InvalidCovariance {
                    spot,
                    reason: "not symmetric",
                });
            }
        }
    }
    invert_spd(&arr(&symmetrise(s)))
        .map(|w| symmetrise(&mat(&w)))
        .ok_or(AttitudeError::InvalidCovariance {
            spot,
            reason: "not positive definite (singular)",
        })
}

fn prepare(frame: &SpotFrame) -> Result<Prepared, AttitudeError> {
    for k in 0..4 {
        if frame.spots[k].iter().any(|v| !v.is_finite()) {
            return Err(AttitudeError::NonFiniteSpot {
                spot: SPOT_NAMES[k],
            });
        }
        if let Some(&value) = frame.spots[k].iter().find(|v| abs(**v) > MAX_COORDINATE_MM) {
            return Err(AttitudeError::SpotOutOfRange {
                spot: SPOT_NAMES[k],
                value,
                limit_mm: MAX_COORDINATE_MM,
            });
        }
    }
    let mut spot_w = [Matrix3::zeros(); 4];
    for k in 0..4 {
        spot_w[k] = check_covariance(&frame.covariances[k], SPOT_NAMES[k])?;
    }
    let l = frame.beam_vectors();
    let mut w = [Matrix3::zeros(); 2];
    for i in 0..2 {
        // The difference of independent spots has the summed covariance.
        let c = symmetrise(&(frame.covariances[2 * i] + frame.covariances[2 * i + 1]));
        w[i] = invert_spd(&arr(&c)).map(|m| symmetrise(&mat(&m))).ok_or(
            AttitudeError::InvalidCovariance {
                spot: SPOT_NAMES[2 * i + 1],
                reason: "the beam's summed covariance is singular",
            },
        )?;
        let sep = l[i].norm();
        let sigma = sqrt(c.trace());
        if !(sep > MIN_SPOT_SEPARATION_SIGMAS * sigma) {
            return Err(AttitudeError::CoincidentSpots {
                beam: BEAM_NAMES[i],
                separation_mm: sep,
                sigmas: sep / sigma,
            });
        }
    }
    Ok(Prepared {
        spots: frame.spots,
        sigma: frame.covariances,
        spot_w,
        l,
        w,
    })
}

/// Normal equations of the attitude fit at `(bt = B^T, lambda)`: parameters
/// `[delta (3), lambda_1, lambda_2]`, residuals `r_i = L_i - lambda_i B^T D l_i`.
struct Normal {
    h: SMatrix<f64, 5, 5>,
    g: SVector<f64, 5>,
    cost: f64,
    /// `J_i^T C_i^-1` for each beam (5x3).
    jtw: [SMatrix<f64, 5, 3>; 2],
}

fn normal_equations(
    bt: &Matrix3<f64>,
    lam: &[f64; 2],
    p: &Prepared,
    d: &[Vector3<f64>; 2],
) -> Normal {
    let mut h = SMatrix::<f64, 5, 5>::zeros();
    let mut g = SVector::<f64, 5>::zeros();
    let mut cost = 0.0;
    let mut jtw = [SMatrix::<f64, 5, 3>::zeros(); 2];
    for i in 0..2 {
        let l = bt * d[i];
        let r = p.l[i] - l * lam[i];
        // l(delta) = exp([delta x]) l = l - [l x] delta + ..., so d r / d delta = lambda [l x];
        // d r / d lambda_i = -l.
        let mut j = SMatrix::<f64, 3, 5>::zeros();
        j.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(skew(&l) * lam[i]));
        j.set_column(3 + i, &(-l));
        let jw = j.transpose() * p.w[i];
        h += jw * j;
        g += jw * r;
        cost += r.dot(&(p.w[i] * r));
        jtw[i] = jw;
    }
    Normal { h, g, cost, jtw }
}

/// TRIAD on the bisectors: maps the body pair (d1 + d2, d1 - d2) onto the measured pair
/// (u1 + u2, u1 - u2), which treats both beams alike. Returns `B^T`.
fn triad(u: &[Vector3<f64>; 2], d: &[Vector3<f64>; 2]) -> Result<Matrix3<f64>, AttitudeError> {
    let frame = |a: &Vector3<f64>, b: &Vector3<f64>| -> Option<Matrix3<f64>> {
        let s = a + b;
        let ns = s.norm();
        if !(ns > 1e-9) {
            return None;
        }
        let e1 = s / ns;
        let dvec = a - b;
        let e2 = dvec - e1 * e1.dot(&dvec);
        let n2 = e2.norm();
        if !(n2 > 1e-9) {
            return None;
        }
        let e2 = e2 / n2;
        Some(Matrix3::from_columns(&[e1, e2, e1.cross(&e2)]))
    };
    let angle = atan2(u[0].cross(&u[1]).norm(), u[0].dot(&u[1]));
    let world =
        frame(&u[0], &u[1]).ok_or(AttitudeError::MeasuredBeamsParallel { angle_rad: angle })?;
    // The geometry was validated (sin(alpha - beta) != 0), so the body frame exists.
    let body =
        frame(&d[0], &d[1]).ok_or(AttitudeError::MeasuredBeamsParallel { angle_rad: angle })?;
    Ok(world * body.transpose())
}

/// Optimal lengths `lambda_i = l_i^T W_i L_i / l_i^T W_i l_i` at a rotation, and the cost.
fn profile_lengths(bt: &Matrix3<f64>, p: &Prepared, d: &[Vector3<f64>; 2]) -> ([f64; 2], f64) {
    let mut lam = [0.0; 2];
    let mut cost = 0.0;
    for i in 0..2 {
        let l = bt * d[i];
        let wl = p.w[i] * l;
        lam[i] = wl.dot(&p.l[i]) / wl.dot(&l);
        let r = p.l[i] - l * lam[i];
        cost += r.dot(&(p.w[i] * r));
    }
    (lam, cost)
}

fn all_finite<'a>(it: impl IntoIterator<Item = &'a f64>) -> bool {
    it.into_iter().all(|v| v.is_finite())
}

fn finish(
    method: Method,
    bt: &Matrix3<f64>,
    lam: [f64; 2],
    chi2: f64,
    rotation_covariance: Matrix3<f64>,
    euler_covariance: Option<Matrix3<f64>>,
    rotation_sensitivity: SMatrix<f64, 3, 12>,
    iterations: u32,
    last_step: f64,
    max_chi2: f64,
) -> Result<AttitudeEstimate, AttitudeError> {
    for i in 0..2 {
        if !(lam[i] > 0.0) {
            return Err(AttitudeError::NegativeBeamLength {
                beam: BEAM_NAMES[i],
            });
        }
    }
    if !(all_finite(bt.iter())
        && all_finite(lam.iter())
        && chi2.is_finite()
        && all_finite(rotation_covariance.iter())
        && all_finite(rotation_sensitivity.iter())
        && euler_covariance.is_none_or(|c| all_finite(c.iter())))
    {
        return Err(AttitudeError::NonFiniteResult { what: "attitude" });
    }
    if !(chi2 <= max_chi2) {
        return Err(AttitudeError::InconsistentSpots {
            chi2,
            limit: max_chi2,
        });
    }
    let matrix = bt.transpose();
    let (yaw, pitch, roll) = matrix_to_euler(&matrix);
    Ok(AttitudeEstimate {
        method,
        yaw,
        pitch,
        roll,
        matrix,
        euler_covariance: euler_covariance.map(|c| symmetrise(&c)),
        rotation_covariance: symmetrise(&rotation_covariance),
        rotation_sensitivity,
        beam_lengths: lam,
        chi2,
        iterations,
        last_step,
    })
}

fn optimal_prepared(
    p: &Prepared,
    options: &AttitudeOptions,
) -> Result<AttitudeEstimate, AttitudeError> {
    let d = options.geometry.body_directions();
    let u = [p.l[0] / p.l[0].norm(), p.l[1] / p.l[1].norm()];
    let mut bt = triad(&u, &d)?;
    let (mut lam, _) = profile_lengths(&bt, p, &d);
    let mut ne = normal_equations(&bt, &lam, p, &d);
    let singular = AttitudeError::SingularInformation { what: "rotation" };
    let mut iterations = 0;
    let mut last_step = f64::INFINITY;
    let mut converged = false;
    while iterations < options.max_iterations {
        iterations += 1;
        let rhs = -ne.g;
        let step =
            solve_spd(&arr(&ne.h), &[rhs[0], rhs[1], rhs[2], rhs[3], rhs[4]]).ok_or(singular)?;
        let dd = Vector3::new(step[0], step[1], step[2]);
        // Gauss-Newton with step halving as a safeguard; from TRIAD the full step is always
        // taken in practice (the residuals are tiny beside the beams' lengths).
        let mut scale = 1.0;
        let mut accepted = false;
        for _ in 0..30 {
            let bt_try = exp_so3(&(dd * scale)) * bt;
            let lam_try = [lam[0] + scale * step[3], lam[1] + scale * step[4]];
            let ne_try = normal_equations(&bt_try, &lam_try, p, &d);
            if ne_try.cost.is_finite() && ne_try.cost <= ne.cost * (1.0 + 1e-10) + 1e-20 {
                bt = bt_try;
                lam = lam_try;
                ne = ne_try;
                accepted = true;
                break;
            }
            scale *= 0.5;
        }
        if !accepted {
            // No decrease even along a tiny step: at the minimum to rounding, if the step is
            // small; otherwise something is badly wrong.
            last_step = dd.norm();
            converged = last_step < 1e-8;
            break;
        }
        last_step = dd.norm() * scale;
        if !last_step.is_finite() {
            break;
        }
        if last_step <= options.step_tolerance {
            converged = true;
            break;
        }
    }
    if !converged {
        return Err(AttitudeError::NotConverged {
            iterations,
            last_step,
        });
    }
    // Covariance: the rotation block of the inverse information, i.e. the inverse of the Schur
    // complement after eliminating the lengths.
    let hinv = mat(&invert_spd(&arr(&ne.h)).ok_or(singular)?);
    let rot_cov: Matrix3<f64> = hinv.fixed_view::<3, 3>(0, 0).into();
    // Sensitivity: d params = -H^-1 sum_i J_i^T W_i dL_i with dL_i = d(second) - d(first).
    let mut k = SMatrix::<f64, 3, 12>::zeros();
    for i in 0..2 {
        let g: Matrix3<f64> = (hinv * ne.jtw[i]).fixed_view::<3, 3>(0, 0).into();
        k.fixed_view_mut::<3, 3>(0, 6 * i).copy_from(&g);
        k.fixed_view_mut::<3, 3>(0, 6 * i + 3).copy_from(&(-g));
    }
    let euler_cov = euler_jacobian(&bt.transpose()).map(|je| je * rot_cov * je.transpose());
    finish(
        Method::Optimal,
        &bt,
        lam,
        ne.cost,
        rot_cov,
        euler_cov,
        k,
        iterations,
        last_step,
        options.max_chi2,
    )
}

fn paper_prepared(
    p: &Prepared,
    geometry: &BeamGeometry,
) -> Result<AttitudeEstimate, AttitudeError> {
    let (alpha, beta) = (geometry.alpha, geometry.beta);
    let (sa, ca, sb, cb) = (sin(alpha), cos(alpha), sin(beta), cos(beta));
    let s = sin(alpha - beta);
    let n = [p.l[0].norm(), p.l[1].norm()];
    let u = [p.l[0] / n[0], p.l[1] / n[1]];
    // Eq. (9): first rows of eqs. (4)-(5).
    let b21 = (u[0].x * cb - u[1].x * ca) / s;
    // Eq. (11): third rows; note sin(beta - alpha) = -s.
    let b13 = (u[0].z * sb - u[1].z * sa) / (-s);
    let b23 = (u[0].z * cb - u[1].z * ca) / s;
    let domain = |quantity: &'static str, value: f64| -> Result<f64, AttitudeError> {
        if value.is_finite() && abs(value) < 1.0 {
            Ok(value)
        } else {
            Err(AttitudeError::PaperDomain { quantity, value })
        }
    };
    // Eq. (6).
    let st = domain("sin(pitch) = B23", b23)?;
    let ct = sqrt((1.0 - st) * (1.0 + st));
    let q = domain("sin(-yaw) = B21 / cos(pitch)", b21 / ct)?;
    let r = domain("sin(roll) = B13 / cos(pitch)", b13 / ct)?;
    let pitch = asin(st);
    let yaw = -asin(q);
    let roll = asin(r);
    let bt = euler_to_matrix(yaw, pitch, roll).transpose();

    // First-order propagation of eqs. (34) (with W L1 = A2 - A1) to all twelve coordinates.
    // Gradients with respect to the unit directions u1, u2 of B21, B23, B13:
    let grad_b21 = [
        Vector3::new(cb / s, 0.0, 0.0),
        Vector3::new(-ca / s, 0.0, 0.0),
    ];
    let grad_b23 = [
        Vector3::new(0.0, 0.0, cb / s),
        Vector3::new(0.0, 0.0, -ca / s),
    ];
    let grad_b13 = [
        Vector3::new(0.0, 0.0, -sb / s),
        Vector3::new(0.0, 0.0, sa / s),
    ];
    let (dq, dr) = (sqrt((1.0 - q) * (1.0 + q)), sqrt((1.0 - r) * (1.0 + r)));
    let mut g_e = SMatrix::<f64, 3, 12>::zeros();
    for i in 0..2 {
        // theta = asin(B23): d theta = d B23 / ct.
        let g_theta = grad_b23[i] / ct;
        // q = B21 / ct with d ct = -B23 d B23 / ct; psi = -asin(q).
        let g_q = grad_b21[i] / ct + grad_b23[i] * (b21 * b23 / (ct * ct * ct));
        let g_psi = -g_q / dq;
        let g_r = grad_b13[i] / ct + grad_b23[i] * (b13 * b23 / (ct * ct * ct));
        let g_gamma = g_r / dr;
        // d u / d L = (I - u u^T) / |L|.
        let proj = (Matrix3::identity() - u[i] * u[i].transpose()) / n[i];
        for (row, gu) in [(0, g_psi), (1, g_theta), (2, g_gamma)] {
            let gl = proj * gu;
            for c in 0..3 {
                g_e[(row, 6 * i + c)] = -gl[c];
                g_e[(row, 6 * i + 3 + c)] = gl[c];
            }
        }
    }
    let mut euler_cov = Matrix3::zeros();
    for k in 0..4 {
        let gk: Matrix3<f64> = g_e.fixed_view::<3, 3>(0, 3 * k).into();
        euler_cov += gk * p.sigma[k] * gk.transpose();
    }
    let m_e = rotation_vector_jacobian(yaw, pitch);
    let rot_cov = m_e * euler_cov * m_e.transpose();
    let k = m_e * g_e;
    let d = geometry.body_directions();
    let (lam, chi2) = profile_lengths(&bt, p, &d);
    // No chi-square limit: the closed form is not a least-squares fit, and away from the level
    // attitude its own excess error alone can push chi2 past any sensible limit.
    finish(
        Method::Paper,
        &bt,
        lam,
        chi2,
        rot_cov,
        Some(euler_cov),
        k,
        0,
        0.0,
        f64::INFINITY,
    )
}

fn attitude_prepared(
    p: &Prepared,
    options: &AttitudeOptions,
) -> Result<AttitudeEstimate, AttitudeError> {
    match options.method {
        Method::Optimal => optimal_prepared(p, options),
        Method::Paper => paper_prepared(p, &options.geometry),
    }
}

/// The model's attitude from one frame of spots, by `options.method` (the optimal estimator by
/// default). Allocates nothing.
pub fn estimate_attitude(
    frame: &SpotFrame,
    options: &AttitudeOptions,
) -> Result<AttitudeEstimate, AttitudeError> {
    options.validate()?;
    let p = prepare(frame)?;
    attitude_prepared(&p, options)
}

/// The paper's closed form, eqs. (9), (11) and (6), with its covariance by first-order
/// propagation (eqs. 34-36 extended to all twelve coordinates and to the normalisation by
/// `|L_i|`). Valid for `|yaw|, |roll| < 90 deg` only (returns [`AttitudeError::PaperDomain`] when an
/// asin argument leaves (-1, 1); inside the domain but beyond 90 deg it silently returns the
/// mirrored angle, which is the paper's limitation). No chi-square limit is applied (see
/// [`AttitudeOptions::max_chi2`]); a reversed spot order is still detected.
pub fn paper_closed_form(
    frame: &SpotFrame,
    geometry: &BeamGeometry,
) -> Result<AttitudeEstimate, AttitudeError> {
    geometry.validate()?;
    let p = prepare(frame)?;
    paper_prepared(&p, geometry)
}

/// The position stage's estimate, its covariance, chi-square and the origin's cross-covariance
/// with the rotation.
type PositionStage<const N: usize> = (SVector<f64, N>, SMatrix<f64, N, N>, f64, Matrix3<f64>);

/// Weighted linear least squares `x = A q` (12 observations), with the first-order covariance of
/// `q` for the two-stage estimator: `dq = N^-1 A^T W (dx - M dDelta)`, `dDelta = K dx`.
fn position_stage<const N: usize>(
    a: &SMatrix<f64, 12, N>,
    x: &SVector<f64, 12>,
    p: &Prepared,
    md: &SMatrix<f64, 12, 3>,
    k: &SMatrix<f64, 3, 12>,
) -> Result<PositionStage<N>, AttitudeError> {
    let singular = AttitudeError::SingularInformation { what: "position" };
    // A^T W, W block diagonal (spots independent).
    let mut atw = SMatrix::<f64, N, 12>::zeros();
    for s in 0..4 {
        let ab = a.fixed_view::<3, N>(3 * s, 0);
        atw.fixed_view_mut::<N, 3>(0, 3 * s)
            .copy_from(&(ab.transpose() * p.spot_w[s]));
    }
    let nmat = atw * a;
    let ninv = mat(&invert_spd(&arr(&nmat)).ok_or(singular)?);
    let mut q = ninv * (atw * x);
    // One step of iterative refinement: the normal equations square the conditioning (beams
    // 10 deg apart locate o along them only to ~1/sin^2(5 deg) of the spots' rounding, ~1e-9 mm
    // for spots tens of metres out); re-solving for the small residual recovers the digits.
    q += ninv * (atw * (x - a * q));
    let res = x - a * q;
    let mut chi2 = 0.0;
    for s in 0..4 {
        let r: Vector3<f64> = res.fixed_view::<3, 1>(3 * s, 0).into();
        chi2 += r.dot(&(p.spot_w[s] * r));
    }
    // With K = 0 this is N^-1 (the ordinary LS covariance); otherwise it carries the rotation's
    // error, correlated with the spots it came from.
    let gain = ninv * atw * (SMatrix::<f64, 12, 12>::identity() - md * k);
    let mut cov = SMatrix::<f64, N, N>::zeros();
    // The origin (first three unknowns) against the rotation `delta = K dx`.
    let mut cross = Matrix3::zeros();
    for s in 0..4 {
        let gs = gain.fixed_view::<N, 3>(0, 3 * s);
        cov += gs * p.sigma[s] * gs.transpose();
        let ks = k.fixed_view::<3, 3>(0, 3 * s);
        cross += gs.fixed_view::<3, 3>(0, 0) * p.sigma[s] * ks.transpose();
    }
    Ok((q, symmetrise(&cov), chi2, cross))
}

fn position_prepared(
    p: &Prepared,
    att: &AttitudeEstimate,
    geometry: &BeamGeometry,
    separation_mm: Option<f64>,
) -> Result<PositionEstimate, AttitudeError> {
    let bt = att.matrix.transpose();
    let d = geometry.body_directions();
    let (la, lb) = (bt * d[0], bt * d[1]);
    let zd: Vector3<f64> = bt.column(2).into();
    // Unknowns q = [o (3), t1 (B1), t2 (B2), t3 (A1), t4 (A2), h]:
    // A1 = o + h zd + t3 lA, A2 = o + h zd + t4 lA, B1 = o + t1 lB, B2 = o + t2 lB.
    let mut a = SMatrix::<f64, 12, 8>::zeros();
    for s in 0..4 {
        a.fixed_view_mut::<3, 3>(3 * s, 0)
            .copy_from(&Matrix3::identity());
    }
    let col_t = [5, 6, 3, 4];
    for s in 0..4 {
        let l = if s < 2 { la } else { lb };
        a.fixed_view_mut::<3, 1>(3 * s, col_t[s]).copy_from(&l);
        if s < 2 {
            a.fixed_view_mut::<3, 1>(3 * s, 7).copy_from(&zd);
        }
    }
    let mut x = SVector::<f64, 12>::zeros();
    for s in 0..4 {
        x.fixed_view_mut::<3, 1>(3 * s, 0).copy_from(&p.spots[s]);
    }
    // The model's dependence on the rotation: each spot is o plus a body-fixed vector v_s, and
    // v_s(delta) = v_s + delta x v_s, so d spot / d delta = -[v_s x].
    let md_of = |t: &[f64; 4], h: f64| -> SMatrix<f64, 12, 3> {
        let mut md = SMatrix::<f64, 12, 3>::zeros();
        for s in 0..4 {
            let v = if s < 2 { zd * h + la * t[s] } else { lb * t[s] };
            md.fixed_view_mut::<3, 3>(3 * s, 0).copy_from(&(-skew(&v)));
        }
        md
    };
    let k = &att.rotation_sensitivity;
    let est = match separation_mm {
        None => {
            // First pass with no rotation term to get the spot parameters the rotation term
            // is evaluated at; the estimate itself does not depend on it.
            let zero_k = SMatrix::<f64, 3, 12>::zeros();
            let (q0, _, _, _) = position_stage::<8>(&a, &x, p, &SMatrix::zeros(), &zero_k)?;
            let t = [q0[5], q0[6], q0[3], q0[4]];
            let (q, cov, chi2, cross) = position_stage::<8>(&a, &x, p, &md_of(&t, q0[7]), k)?;
            Ok(PositionEstimate {
                origin: Vector3::new(q[0], q[1], q[2]),
                origin_covariance: cov.fixed_view::<3, 3>(0, 0).into(),
                origin_rotation_covariance: cross,
                separation: q[7],
                separation_variance: Some(cov[(7, 7)]),
                spot_parameters: [q[5], q[6], q[3], q[4]],
                chi2,
            })
        }
        Some(h) => {
            let a7: SMatrix<f64, 12, 7> = a.fixed_view::<12, 7>(0, 0).into();
            let mut xh = x;
            for s in 0..2 {
                let v: Vector3<f64> = xh.fixed_view::<3, 1>(3 * s, 0) - zd * h;
                xh.fixed_view_mut::<3, 1>(3 * s, 0).copy_from(&v);
            }
            let zero_k = SMatrix::<f64, 3, 12>::zeros();
            let (q0, _, _, _) = position_stage::<7>(&a7, &xh, p, &SMatrix::zeros(), &zero_k)?;
            let t = [q0[5], q0[6], q0[3], q0[4]];
            let (q, cov, chi2, cross) = position_stage::<7>(&a7, &xh, p, &md_of(&t, h), k)?;
            Ok(PositionEstimate {
                origin: Vector3::new(q[0], q[1], q[2]),
                origin_covariance: cov.fixed_view::<3, 3>(0, 0).into(),
                origin_rotation_covariance: cross,
                separation: h,
                separation_variance: None,
                spot_parameters: [q[5], q[6], q[3], q[4]],
                chi2,
            })
        }
    }?;
    let ok = est
        .origin
        .iter()
        .chain(est.origin_covariance.iter())
        .chain(est.origin_rotation_covariance.iter())
        .all(|v| v.is_finite())
        && est.separation.is_finite()
        && est.chi2.is_finite()
        && est.separation_variance.is_none_or(f64::is_finite);
    if !ok {
        return Err(AttitudeError::NonFiniteResult { what: "position" });
    }
    Ok(est)
}

/// The model's position given its attitude: weighted linear least squares of
/// `B1 = o + t1 lB`, `B2 = o + t2 lB`, `A1 = o + h zd + t3 lA`, `A2 = o + h zd + t4 lA` over the
/// twelve spot coordinates, with `lA, lB, zd` from `attitude` and `h` given
/// (`separation_mm`) or estimated. The covariance is first order and includes the attitude's
/// uncertainty through `attitude.rotation_sensitivity`. Allocates nothing.
///
/// With `h` estimated, the optimal attitude followed by this fit is the joint maximum-likelihood
/// pose of the twelve-coordinate model (the line offsets are free given any rotation, so the
/// rotation's likelihood depends on the differences only). With `h` given, the known separation
/// also carries a little information about the rotation, which this two-stage estimate does not
/// use; its reported covariance is that of the two-stage estimate, so it stays honest.
pub fn estimate_position(
    frame: &SpotFrame,
    attitude: &AttitudeEstimate,
    geometry: &BeamGeometry,
    separation_mm: Option<f64>,
) -> Result<PositionEstimate, AttitudeError> {
    geometry.validate()?;
    if let Some(h) = separation_mm
        && !h.is_finite()
    {
        return Err(AttitudeError::InvalidOption {
            field: "separation_mm",
            reason: "must be finite (mm), or None to estimate it",
        });
    }
    let p = prepare(frame)?;
    position_prepared(&p, attitude, geometry, separation_mm)
}

/// Attitude and position of one frame. Allocates nothing.
pub fn estimate_pose(frame: &SpotFrame, options: &AttitudeOptions) -> Result<Pose, AttitudeError> {
    options.validate()?;
    let p = prepare(frame)?;
    let attitude = attitude_prepared(&p, options)?;
    let position = position_prepared(&p, &attitude, &options.geometry, options.separation_mm)?;
    Ok(Pose { attitude, position })
}

/// Poses of many frames, written into `out` (one slot per frame; a frame that fails gets its
/// error in its slot). Returns the number of frames that succeeded, or an error if the options
/// are invalid or the slices differ in length. Allocates nothing.
pub fn estimate_poses(
    frames: &[SpotFrame],
    options: &AttitudeOptions,
    out: &mut [Result<Pose, AttitudeError>],
) -> Result<usize, AttitudeError> {
    if frames.len() != out.len() {
        return Err(AttitudeError::LengthMismatch {
            frames: frames.len(),
            outputs: out.len(),
        });
    }
    options.validate()?;
    let mut ok = 0;
    for (f, o) in frames.iter().zip(out.iter_mut()) {
        *o = estimate_pose(f, options);
        ok += usize::from(o.is_ok());
    }
    Ok(ok)
}

/// Poses of many frames as a vector (one result per frame). Errors only if the options are
/// invalid.
#[cfg(feature = "alloc")]
pub fn estimate_poses_vec(
    frames: &[SpotFrame],
    options: &AttitudeOptions,
) -> Result<alloc::vec::Vec<Result<Pose, AttitudeError>>, AttitudeError> {
    options.validate()?;
    Ok(frames.iter().map(|f| estimate_pose(f, options)).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rotation::log_so3;
    use core::f64::consts::{FRAC_PI_2, PI};
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};

    const DEG: f64 = PI / 180.0;

    fn paper_frame(y: f64, p: f64, r: f64, sigma: f64) -> (Matrix3<f64>, SpotFrame) {
        let b = euler_to_matrix(y, p, r);
        let spots = screen_spots(
            &b,
            &Vector3::new(12.0, -30.0, 1500.0),
            80.0,
            &BeamGeometry::paper(),
            3500.0,
        )
        .unwrap();
        (b, SpotFrame::isotropic(spots, sigma))
    }

    #[test]
    fn screen_spots_lie_on_the_screens_and_on_the_beams() {
        let (b, f) = paper_frame(0.2, -0.1, 0.3, 0.1);
        let [a1, a2, b1, b2] = f.spots;
        assert!((a1.x + 3500.0).abs() < 1e-9 && (a2.x - 3500.0).abs() < 1e-9);
        assert!((b1.x + 3500.0).abs() < 1e-9 && (b2.x - 3500.0).abs() < 1e-9);
        let d = BeamGeometry::paper().body_directions();
        let la = b.transpose() * d[0];
        assert!(((a2 - a1).normalize() - la).norm() < 1e-15);
        // Beam B passes through the origin.
        let o = Vector3::new(12.0, -30.0, 1500.0);
        assert!((b1 - o).cross(&(b2 - o)).norm() < 1e-6);
    }

    #[test]
    fn optimal_and_paper_agree_without_noise() {
        let mut rng = StdRng::seed_from_u64(6);
        for _ in 0..200 {
            let (y, p, r) = (
                rng.random_range(-0.8..0.8),
                rng.random_range(-0.5..0.5),
                rng.random_range(-0.7..0.7),
            );
            let (_, f) = paper_frame(y, p, r, 0.1);
            for method in [Method::Optimal, Method::Paper] {
                let opts = AttitudeOptions {
                    method,
                    ..Default::default()
                };
                let e = estimate_attitude(&f, &opts).unwrap();
                assert!(
                    (e.yaw - y).abs() < 1e-12
                        && (e.pitch - p).abs() < 1e-12
                        && (e.roll - r).abs() < 1e-12,
                    "{method:?}"
                );
                assert!(e.chi2 < 1e-12);
            }
        }
    }

    /// Finite-difference check of a `3 x 12` sensitivity of an estimator's rotation.
    fn check_sensitivity(f: &SpotFrame, opts: &AttitudeOptions) {
        let e = estimate_attitude(f, opts).unwrap();
        let h = 1e-4;
        for c in 0..12 {
            let mut fp = *f;
            let mut fm = *f;
            fp.spots[c / 3][c % 3] += h;
            fm.spots[c / 3][c % 3] -= h;
            let bp = estimate_attitude(&fp, opts).unwrap().matrix;
            let bm = estimate_attitude(&fm, opts).unwrap().matrix;
            // B^T(x + h) = exp([delta x]) B^T(x - h).
            let fd = log_so3(&(bp.transpose() * bm)) / (2.0 * h);
            let an = e.rotation_sensitivity.column(c);
            assert!(
                (fd - an).norm() < 1e-6 * an.norm() + 1e-13,
                "{:?} column {c}: {fd} vs {an}",
                opts.method
            );
        }
        // The optimal estimator's covariance is the propagated one, K S K^T.
        let mut kk = Matrix3::zeros();
        for s in 0..4 {
            let ks: Matrix3<f64> = e.rotation_sensitivity.fixed_view::<3, 3>(0, 3 * s).into();
            kk += ks * f.covariances[s] * ks.transpose();
        }
        assert!((kk - e.rotation_covariance).amax() < 1e-9 * e.rotation_covariance.amax());
    }

    #[test]
    fn sensitivities_match_finite_differences() {
        let (_, mut f) = paper_frame(40.0 * DEG, 25.0 * DEG, -35.0 * DEG, 0.1);
        // Anisotropic, correlated covariances.
        f.covariances[1] = Matrix3::new(0.02, 0.004, 0.0, 0.004, 0.01, -0.002, 0.0, -0.002, 0.03);
        f.covariances[2] = Matrix3::new(0.005, 0.0, 0.001, 0.0, 0.02, 0.0, 0.001, 0.0, 0.01);
        for method in [Method::Optimal, Method::Paper] {
            check_sensitivity(
                &f,
                &AttitudeOptions {
                    method,
                    ..Default::default()
                },
            );
        }
    }

    #[test]
    fn position_covariance_matches_finite_differences() {
        let (_, f) = paper_frame(-30.0 * DEG, 20.0 * DEG, 35.0 * DEG, 0.1);
        for sep in [None, Some(80.0)] {
            let opts = AttitudeOptions {
                separation_mm: sep,
                ..Default::default()
            };
            let pose = estimate_pose(&f, &opts).unwrap();
            assert!((pose.position.origin - Vector3::new(12.0, -30.0, 1500.0)).norm() < 1e-9);
            assert!((pose.position.separation - 80.0).abs() < 1e-9);
            let h = 1e-4;
            let mut cov = Matrix3::zeros();
            let mut cross = Matrix3::zeros();
            let mut var_h = 0.0;
            let b0 = pose.attitude.matrix;
            for c in 0..12 {
                let mut fp = f;
                let mut fm = f;
                fp.spots[c / 3][c % 3] += h;
                fm.spots[c / 3][c % 3] -= h;
                let pp = estimate_pose(&fp, &opts).unwrap();
                let pm = estimate_pose(&fm, &opts).unwrap();
                let g = (pp.position.origin - pm.position.origin) / (2.0 * h);
                // The world-frame rotation vector: B^T = exp([delta x]) B0^T.
                let dp = log_so3(&(pp.attitude.matrix.transpose() * b0));
                let dm = log_so3(&(pm.attitude.matrix.transpose() * b0));
                let k = (dp - dm) / (2.0 * h);
                // Isotropic noise: cov = sum_c g g^T sigma^2.
                cov += g * g.transpose() * 0.01;
                cross += g * k.transpose() * 0.01;
                var_h += sq((pp.position.separation - pm.position.separation) / (2.0 * h)) * 0.01;
            }
            let got = pose.position.origin_covariance;
            assert!(
                (got - cov).amax() < 1e-6 * cov.amax(),
                "{sep:?}: {got} vs {cov}"
            );
            let got = pose.position.origin_rotation_covariance;
            assert!(
                cross.amax() > 0.0 && (got - cross).amax() < 1e-5 * cross.amax(),
                "{sep:?}: {got} vs {cross}"
            );
            if sep.is_none() {
                let v = pose.position.separation_variance.unwrap();
                assert!((v - var_h).abs() < 1e-6 * var_h, "{v} vs {var_h}");
            } else {
                assert!(pose.position.separation_variance.is_none());
            }
        }
    }

    #[test]
    fn bad_input_gives_typed_errors() {
        let (_, f) = paper_frame(0.1, 0.2, 0.3, 0.1);
        let opts = AttitudeOptions::default();
        let mut g = f;
        g.spots[2].y = f64::NAN;
        assert_eq!(
            estimate_attitude(&g, &opts),
            Err(AttitudeError::NonFiniteSpot { spot: "B1" })
        );
        let mut g = f;
        g.spots[3].x = 2e9;
        assert!(matches!(
            estimate_attitude(&g, &opts),
            Err(AttitudeError::SpotOutOfRange { spot: "B2", .. })
        ));
        let mut g = f;
        g.spots[1] = g.spots[0] + Vector3::new(1e-3, 0.0, 0.0);
        assert!(matches!(
            estimate_attitude(&g, &opts),
            Err(AttitudeError::CoincidentSpots { beam: "A", .. })
        ));
        let mut g = f;
        g.covariances[3] = Matrix3::from_diagonal(&Vector3::new(0.01, 0.01, 0.0));
        assert!(matches!(
            estimate_attitude(&g, &opts),
            Err(AttitudeError::InvalidCovariance { spot: "B2", .. })
        ));
        let mut g = f;
        g.covariances[0][(0, 1)] = 0.005;
        assert!(matches!(
            estimate_attitude(&g, &opts),
            Err(AttitudeError::InvalidCovariance {
                reason: "not symmetric",
                ..
            })
        ));
        let mut g = f;
        g.covariances[0][(2, 2)] = f64::INFINITY;
        assert!(matches!(
            estimate_attitude(&g, &opts),
            Err(AttitudeError::InvalidCovariance {
                reason: "not finite",
                ..
            })
        ));
        let par = AttitudeOptions {
            geometry: BeamGeometry {
                alpha: 0.1,
                beta: 0.1,
            },
            ..opts
        };
        assert!(matches!(
            estimate_attitude(&f, &par),
            Err(AttitudeError::ParallelBeams { .. })
        ));
        assert!(matches!(
            BeamGeometry::new(f64::NAN, 0.0),
            Err(AttitudeError::InvalidGeometry { .. })
        ));
        // Spot order of beam B reversed.
        let mut g = f;
        g.spots.swap(2, 3);
        for method in [Method::Optimal, Method::Paper] {
            let r = estimate_attitude(&g, &AttitudeOptions { method, ..opts });
            assert!(
                matches!(
                    r,
                    Err(AttitudeError::NegativeBeamLength { .. }
                        | AttitudeError::InconsistentSpots { .. }
                        | AttitudeError::PaperDomain { .. })
                ),
                "{method:?}: {r:?}"
            );
        }
        // Both beams are the same spots.
        let mut g = f;
        g.spots[2] = g.spots[0];
        g.spots[3] = g.spots[1];
        assert!(matches!(
            estimate_attitude(&g, &opts),
            Err(AttitudeError::MeasuredBeamsParallel { .. })
        ));
        // Wrong beam angle: the spots do not fit.
        let wrong = AttitudeOptions {
            geometry: BeamGeometry {
                alpha: 6.0 * DEG,
                beta: -5.0 * DEG,
            },
            ..opts
        };
        assert!(matches!(
            estimate_attitude(&f, &wrong),
            Err(AttitudeError::InconsistentSpots { .. })
        ));
        // Options.
        for bad in [
            AttitudeOptions {
                max_iterations: 0,
                ..opts
            },
            AttitudeOptions {
                step_tolerance: f64::NAN,
                ..opts
            },
            AttitudeOptions {
                max_chi2: 0.0,
                ..opts
            },
            AttitudeOptions {
                separation_mm: Some(f64::INFINITY),
                ..opts
            },
        ] {
            assert!(matches!(
                estimate_attitude(&f, &bad),
                Err(AttitudeError::InvalidOption { .. })
            ));
        }
        // Paper domain: an inconsistent pair of directions whose B23 exceeds 1.
        let mut g = f;
        g.spots[1] = g.spots[0] + Vector3::new(1000.0, 0.0, 7000.0);
        g.spots[3] = g.spots[2] + Vector3::new(1000.0, 0.0, -7000.0);
        let r = paper_closed_form(&g, &BeamGeometry::paper());
        assert!(matches!(r, Err(AttitudeError::PaperDomain { .. })), "{r:?}");
        // Beams parallel to the screens make no spots.
        let r = screen_spots(
            &euler_to_matrix(FRAC_PI_2 - 5.0 * DEG, 0.0, 0.0),
            &Vector3::zeros(),
            0.0,
            &BeamGeometry::paper(),
            3500.0,
        );
        assert!(matches!(
            r,
            Err(AttitudeError::BeamParallelToScreens { beam: "A", .. })
        ));
        // Every error formats.
        let e = AttitudeError::NotConverged {
            iterations: 3,
            last_step: 1.0,
        };
        assert!(std::format!("{e}").contains("did not converge"));
    }

    #[test]
    fn garbage_input_never_panics() {
        // Random spots over many orders of magnitude, random (often invalid) covariances and
        // geometries: every call returns, with a value or a typed error.
        let mut rng = StdRng::seed_from_u64(7);
        let specials = [
            0.0,
            -0.0,
            1e-300,
            1e300,
            f64::MAX,
            f64::MIN_POSITIVE,
            f64::NAN,
            f64::INFINITY,
        ];
        for _ in 0..20000 {
            let val = |rng: &mut StdRng| -> f64 {
                if rng.random_range(0..10) == 0 {
                    specials[rng.random_range(0..specials.len())]
                } else {
                    rng.random_range(-1.0..1.0) * 10f64.powi(rng.random_range(-20..20))
                }
            };
            let mut f = SpotFrame::isotropic([Vector3::zeros(); 4], 0.1);
            for k in 0..4 {
                f.spots[k] = Vector3::new(val(&mut rng), val(&mut rng), val(&mut rng));
                if rng.random_range(0..4) == 0 {
                    let m = Matrix3::from_fn(|_, _| val(&mut rng));
                    f.covariances[k] = m * m.transpose();
                }
            }
            let geometry = if rng.random_range(0..4) == 0 {
                BeamGeometry {
                    alpha: val(&mut rng),
                    beta: val(&mut rng),
                }
            } else {
                BeamGeometry::paper()
            };
            for method in [Method::Optimal, Method::Paper] {
                for separation_mm in [None, Some(val(&mut rng))] {
                    let opts = AttitudeOptions {
                        geometry,
                        method,
                        separation_mm,
                        ..Default::default()
                    };
                    if let Ok(pose) = estimate_pose(&f, &opts) {
                        // A result is never silently non-finite.
                        let a = &pose.attitude;
                        assert!(a.angles().iter().all(|v| v.is_finite()), "{f:?}");
                        assert!(a.rotation_covariance.iter().all(|v| v.is_finite()), "{f:?}");
                        assert!(pose.position.origin.iter().all(|v| v.is_finite()), "{f:?}");
                        assert!(
                            pose.position
                                .origin_covariance
                                .iter()
                                .all(|v| v.is_finite()),
                            "{f:?}"
                        );
                    }
                }
            }
            let q = [val(&mut rng), val(&mut rng), val(&mut rng), val(&mut rng)];
            let _ = quaternion_to_euler(&q);
            let m = Matrix3::from_fn(|_, _| val(&mut rng));
            let _ = (
                matrix_to_euler(&m),
                matrix_to_quaternion(&m),
                euler_jacobian(&m),
            );
        }
    }

    #[test]
    fn batch_checks_lengths() {
        let (_, f) = paper_frame(0.1, 0.2, 0.3, 0.1);
        let frames = [f, f];
        let mut out = [Err(AttitudeError::SingularInformation { what: "x" }); 1];
        assert_eq!(
            estimate_poses(&frames, &AttitudeOptions::default(), &mut out),
            Err(AttitudeError::LengthMismatch {
                frames: 2,
                outputs: 1
            })
        );
    }
}
