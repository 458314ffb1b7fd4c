//! Triangulation of a laser spot from calibrated cameras (paper section 3.3, eqs. 31-33), an
//! optimal (maximum-likelihood) refinement, and the spot's covariance.
//!
//! # Linear triangulation (eqs. 31-33)
//!
//! A calibrated camera turns the observed pixel into the ideal (undistorted) sensor point
//! `(Xu, Yu)` (mm, [`Camera::undistort_pixel`]). With `r1, r2, r3` the rows of the rotation
//! (world to camera) and `T = (Tx, Ty, Tz)`, the pinhole `Xu = f Xc / Zc`, `Yu = f Yc / Zc`
//! becomes two equations linear in the world point `P` (eq. 31 for one camera, eq. 32 for the
//! next):
//!
//! ```text
//! (Xu r3 - f r1) . P = f Tx - Xu Tz
//! (Yu r3 - f r2) . P = f Ty - Yu Tz
//! ```
//!
//! In the paper's notation `a x + b y + c z + d = 0` with `(a, b, c) = Xu r3 - f r1` and
//! `d = Xu Tz - f Tx` (see [`linear_equations`]). Two or more cameras give the overdetermined
//! system `A x + b = 0` of eq. (33), solved here through its 3x3 normal equations.
//!
//! **Row weighting.** Each equation describes a plane through the camera's optical centre
//! that contains the back-projected ray. In the paper's raw form the residual of an equation is
//! `Zc (Xu - f Xc / Zc)`, depth times an image error, in mm^2: a far camera weighs more than a
//! near one for no statistical reason. [`LinearWeighting::UnitRows`] (the default) divides each
//! equation by the norm of its coefficient vector, `sqrt(Xu^2 + f^2)`, so its residual is the
//! *distance in mm from `P` to that plane*: every equation has unit weight in object-space
//! millimetres, independent of focal length, field angle and the arbitrary scale of the
//! equation. [`LinearWeighting::Paper`] keeps the raw rows for comparison. Neither is
//! statistically optimal (object-space distance grows with depth while pixel noise does not);
//! the optimal estimator below is.
//!
//! The normal equations are solved relative to a reference point and then once more relative to
//! the first solution (one step of iterative refinement), so the large offsets of a 7 m rig do
//! not cost digits.
//!
//! # Optimal triangulation
//!
//! [`triangulate_optimal`] starts from the linear solution and minimises the sum over cameras
//! of `r^T W r`, `r` the reprojection error in pixels of the observed (distorted) spot and `W`
//! the inverse of the observation's 2x2 pixel covariance (default `sigma_px^2 I`), by
//! Gauss-Newton with backtracking. With Gaussian pixel noise this is the maximum-likelihood
//! estimate. The Jacobian is `d pixel / d Pc` from [`Camera::project_with_jacobian`] times
//! `d Pc / d P = R`. With a [`Plane`] constraint (the screen the spot lies on) the point is
//! parameterised as `P = p0 + a e1 + b e2` with an orthonormal basis `e1, e2` of the plane and
//! two unknowns.
//!
//! The reported covariance is the inverse of the Gauss-Newton information
//! `sum J^T W J` at the solution (for the plane, `E (E^T H E)^-1 E^T`, rank 2). It is the
//! first-order propagation of the stated pixel covariances; it is *not* rescaled by the
//! residual (with two cameras the redundancy is one, far too little to estimate a variance
//! factor). `chi2` (the weighted cost, with `2 n - 3` degrees of freedom, `2 n - 2` on a plane)
//! and `rms_px` let the caller test the stated noise.
//!
//! # Checks
//!
//! Every input is checked before it is used: at least two observations (one with a plane),
//! finite pixels, symmetric positive-definite covariances, valid cameras and options. Rays less
//! than `min_ray_angle_rad` apart (default 0.5 deg) are refused as
//! [`TriangulationError::NearParallelRays`], reporting the largest angle found; with a plane
//! the geometry is accepted if some pair of rays is that far apart or some ray meets the plane
//! at least at that angle. A solution on or behind a camera's image plane is
//! [`TriangulationError::PointBehindCamera`]. Nothing panics on bad input.
//!
//! # Many spots
//!
//! [`triangulate_batch`] solves many spots seen by the same cameras (cameras given once,
//! pixels spot-major) into caller-provided slices; a failing spot does not stop the batch. With
//! the `alloc` feature [`triangulate_batch_vec`] returns vectors instead.
//! [`triangulate_linear_batch`] is the linear method's batch: the cameras' constants are
//! gathered once and spots are solved several at a time in vector instructions, which makes it
//! several times faster per spot than [`triangulate_linear_with`] with the same results.
//!
//! Everything works on borrowed data with fixed-size matrices: no heap allocation (the
//! `triangulation_alloc` test proves it with a counting allocator).

mod linear_batch;

pub use linear_batch::{LinearBatchSummary, triangulate_linear_batch};

use crate::camera::{Camera, CameraError};
// math's SPD solves kept: a per-spot hot path, and nalgebra's round and refuse differently.
use crate::math::{Spd3, abs, atan2, invert_spd, solve_spd, sqrt};
use nalgebra::{Matrix2, Matrix3, Matrix3x2, Vector2, Vector3};

const DEG: f64 = core::f64::consts::PI / 180.0;

/// `x` is finite and `> 0` (false for NaN).
#[inline]
fn positive_finite(x: f64) -> bool {
    x.is_finite() && x > 0.0
}

/// One camera's view of a spot: the camera, the observed (distorted) pixel and optionally its
/// 2x2 covariance (px^2).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation<'a> {
    /// The calibrated camera.
    pub camera: &'a Camera,
    /// Observed pixel `(u, v)`, origin at the top-left pixel's centre.
    pub pixel: Vector2<f64>,
    /// Covariance of the pixel (px^2); `None` uses `sigma_px^2 I` from the options.
    pub covariance: Option<Matrix2<f64>>,
}

impl<'a> Observation<'a> {
    /// An observation with the default isotropic covariance.
    pub fn new(camera: &'a Camera, pixel: Vector2<f64>) -> Self {
        Observation {
            camera,
            pixel,
            covariance: None,
        }
    }

    /// The same observation with the given pixel covariance (px^2).
    #[must_use]
    pub fn with_covariance(self, covariance: Matrix2<f64>) -> Self {
        Observation {
            covariance: Some(covariance),
            ..self
        }
    }
}

/// A plane `n . (P - point) = 0`, such as a screen. `normal` need not be unit length (it is
/// normalised where used) but must be finite and non-zero.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Plane {
    /// A point of the plane (mm, world frame).
    pub point: Vector3<f64>,
    /// The plane's normal (world frame).
    pub normal: Vector3<f64>,
}

impl Plane {
    /// The plane through `point` with normal `normal`.
    pub fn new(point: Vector3<f64>, normal: Vector3<f64>) -> Self {
        Plane { point, normal }
    }

    /// Signed distance of `p` from the plane (mm), positive on the normal's side.
    pub fn signed_distance(&self, p: &Vector3<f64>) -> f64 {
        self.normal.dot(&(p - self.point)) / self.normal.norm()
    }

    /// Unit normal and an orthonormal basis `E = [e1 e2]` of the plane, `e1 x e2 = n`.
    fn basis(&self) -> Result<(Vector3<f64>, Matrix3x2<f64>), TriangulationError> {
        let bad = |reason| TriangulationError::InvalidOption {
            name: "plane",
            reason,
        };
        if !self
            .point
            .iter()
            .chain(self.normal.iter())
            .all(|v| v.is_finite())
        {
            return Err(bad("point or normal is not finite"));
        }
        let len = self.normal.norm();
        if !positive_finite(len) {
            return Err(bad("normal is zero"));
        }
        let n = self.normal / len;
        // The coordinate axis least aligned with n, made orthogonal to it.
        let (ax, ay, az) = (abs(n.x), abs(n.y), abs(n.z));
        let axis = if ax <= ay && ax <= az {
            Vector3::x()
        } else if ay <= az {
            Vector3::y()
        } else {
            Vector3::z()
        };
        let e1 = n.cross(&axis).normalize();
        let e2 = n.cross(&e1);
        Ok((n, Matrix3x2::from_columns(&[e1, e2])))
    }
}

/// How the linear method weighs its equations (see the module documentation).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum LinearWeighting {
    /// Each equation divided by the norm of its coefficients: residuals are distances in mm
    /// from the point to the plane the equation describes. The default.
    #[default]
    UnitRows,
    /// The equations as the paper writes them (eq. 31), unscaled.
    Paper,
}

/// Options of the triangulation.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TriangulationOptions {
    /// Standard deviation of each pixel coordinate (px) for observations without their own
    /// covariance. Set it to your spot centroid's noise: the reported covariance scales with
    /// its square. Default 0.1 px.
    pub sigma_px: f64,
    /// Constrain the point to this plane (the screen). With a plane one camera suffices.
    pub plane: Option<Plane>,
    /// Smallest acceptable angle between two rays (and, with a plane, between a ray and the
    /// plane), radians. Default 0.5 deg.
    pub min_ray_angle_rad: f64,
    /// Iteration limit of Gauss-Newton. Default 20.
    pub max_iterations: u32,
    /// Convergence when the last step is below this many standard deviations of the point
    /// (`sqrt(dx^T H dx)`). Default 1e-9.
    pub tolerance: f64,
    /// Row weighting of the linear method (also the starting value of the optimal one).
    pub linear_weighting: LinearWeighting,
}

impl Default for TriangulationOptions {
    fn default() -> Self {
        TriangulationOptions {
            sigma_px: 0.1,
            plane: None,
            min_ray_angle_rad: 0.5 * DEG,
            max_iterations: 20,
            tolerance: 1e-9,
            linear_weighting: LinearWeighting::UnitRows,
        }
    }
}

impl TriangulationOptions {
    fn validate(&self) -> Result<(), TriangulationError> {
        let bad = |name, reason| Err(TriangulationError::InvalidOption { name, reason });
        if !positive_finite(self.sigma_px) {
            return bad("sigma_px", "must be finite and positive (pixels)");
        }
        let angle = self.min_ray_angle_rad;
        if !(angle.is_finite() && (0.0..0.5 * core::f64::consts::PI).contains(&angle)) {
            return bad("min_ray_angle_rad", "must be in [0, pi/2) radians");
        }
        if self.max_iterations == 0 {
            return bad("max_iterations", "must be at least 1");
        }
        if !positive_finite(self.tolerance) {
            return bad(
                "tolerance",
                "must be finite and positive (standard deviations)",
            );
        }
        if let Some(plane) = &self.plane {
            plane.basis()?;
        }
        Ok(())
    }
}

/// Why a triangulation failed; each message says what to do. Observation indices count from 0
/// in the order given (in the batch API, the camera's index).
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error, serde::Serialize)]
pub enum TriangulationError {
    /// Too few cameras see the spot.
    #[error(
        "{got} observation(s) cannot fix a point in space: give at least {need} (two cameras, or \
         one camera with a plane constraint)"
    )]
    TooFewObservations {
        /// Number of observations given.
        got: usize,
        /// Number needed.
        need: usize,
    },
    /// A pixel is NaN or infinite.
    #[error(
        "observation {observation}: the {what} is not finite (NaN or infinity); drop the \
         observation or fix its source"
    )]
    NonFinite {
        /// Index of the observation.
        observation: usize,
        /// `"pixel"` or `"covariance"`.
        what: &'static str,
    },
    /// A pixel covariance is not symmetric positive definite.
    #[error(
        "observation {observation}: the pixel covariance is {reason}; give a symmetric \
         positive-definite 2x2 matrix in px^2, or none for the isotropic default"
    )]
    InvalidCovariance {
        /// Index of the observation.
        observation: usize,
        /// What is wrong.
        reason: &'static str,
    },
    /// A camera's parameters are invalid.
    #[error("observation {observation}: invalid camera: {error}")]
    InvalidCamera {
        /// Index of the observation.
        observation: usize,
        /// What the camera check found.
        error: CameraError,
    },
    /// An option is out of range.
    #[error("invalid option `{name}`: {reason}")]
    InvalidOption {
        /// Which option.
        name: &'static str,
        /// What is wrong.
        reason: &'static str,
    },
    /// The solution lies on or behind a camera's image plane.
    #[error(
        "the point is behind the camera of observation {observation} (depth {depth_mm:.4} mm \
         along its optical axis): the pixels are probably not of the same spot, or a camera \
         pose is wrong"
    )]
    PointBehindCamera {
        /// Index of the observation.
        observation: usize,
        /// Depth `Zc` of the point in that camera (mm).
        depth_mm: f64,
    },
    /// The point cannot be projected into a camera (outside its lens model's valid field).
    #[error(
        "observation {observation}: the point cannot be projected ({error}); the pixels are \
         probably not of the same spot"
    )]
    Projection {
        /// Index of the observation.
        observation: usize,
        /// The camera model's error.
        error: CameraError,
    },
    /// The rays are too close to parallel to fix the depth.
    #[error(
        "the rays are nearly parallel (largest angle between two rays {angle_deg:.4} deg, below \
         the minimum {min_deg:.4} deg): depth along the rays is undetermined; use cameras with a \
         wider baseline, or constrain the point to a plane"
    )]
    NearParallelRays {
        /// Largest angle between two rays (degrees).
        angle_deg: f64,
        /// The minimum from the options (degrees).
        min_deg: f64,
    },
    /// With a plane constraint, every ray grazes the plane (and the rays are not a usable
    /// stereo pair).
    #[error(
        "the rays meet the constraint plane at a grazing angle (largest {angle_deg:.4} deg, \
         below the minimum {min_deg:.4} deg): the point on the plane is undetermined; check \
         the plane, or view it more squarely"
    )]
    RayParallelToPlane {
        /// Largest angle between a ray and the plane (degrees).
        angle_deg: f64,
        /// The minimum from the options (degrees).
        min_deg: f64,
    },
    /// The normal equations are singular to working precision.
    #[error(
        "the normal equations are singular: the observations do not determine the point \
         (coincident rays or cameras); check for duplicated observations"
    )]
    Singular,
    /// Gauss-Newton did not converge.
    #[error(
        "no convergence after {iterations} iterations (RMS {rms_px:.4} px, last step \
         {step_sigma:.3e} standard deviations); the pixels may not be of the same spot, or \
         raise max_iterations"
    )]
    NotConverged {
        /// Iterations done.
        iterations: u32,
        /// RMS reprojection error at the last point (px).
        rms_px: f64,
        /// Size of the last step in standard deviations of the point.
        step_sigma: f64,
    },
    /// A batch slice has the wrong length.
    #[error(
        "`{what}` has {got} entries but {expected} are needed (spot-major layout: spot s, camera \
         c at index s * cameras + c); make the slices agree"
    )]
    LengthMismatch {
        /// Which slice.
        what: &'static str,
        /// Its length.
        got: usize,
        /// The length needed.
        expected: usize,
    },
}

/// The result of [`triangulate_optimal`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Triangulated {
    /// The spot (mm, world frame).
    pub point: Vector3<f64>,
    /// Its covariance (mm^2), propagated from the pixel covariances. Rank 2 (zero along the
    /// normal) with a plane constraint.
    pub covariance: Matrix3<f64>,
    /// Root mean square over observations of the reprojection distance (px).
    pub rms_px: f64,
    /// Weighted cost `sum r^T W r` (chi-square with `2 n - 3` degrees of freedom, `2 n - 2`
    /// with a plane, when the stated covariances are right).
    pub chi2: f64,
    /// Gauss-Newton iterations taken.
    pub iterations: u32,
}

impl Triangulated {
    /// Standard deviations of the three coordinates (mm).
    pub fn std_mm(&self) -> Vector3<f64> {
        Vector3::new(
            sqrt(self.covariance[(0, 0)].max(0.0)),
            sqrt(self.covariance[(1, 1)].max(0.0)),
            sqrt(self.covariance[(2, 2)].max(0.0)),
        )
    }
}

// ---------------------------------------------------------------------------------------------
// Internals. The solvers read observations through a closure `obs(i)`, so that the per-spot
// and batch paths share one implementation without collecting observations anywhere.

/// Whether the cameras still need to be checked (the batch checks them once).
#[derive(Clone, Copy, PartialEq)]
enum CameraCheck {
    Validate,
    Trusted,
}

/// Inverse of a 2x2 pixel covariance, checked.
fn information(cov: &Option<Matrix2<f64>>, sigma_px: f64) -> Result<Matrix2<f64>, &'static str> {
    let Some(c) = cov else {
        return Ok(Matrix2::identity() / (sigma_px * sigma_px));
    };
    if !c.iter().all(|v| v.is_finite()) {
        return Err("not finite");
    }
    let (a, b, b2, d) = (c[(0, 0)], c[(0, 1)], c[(1, 0)], c[(1, 1)]);
    if abs(b - b2) > 1e-9 * (abs(a) + abs(d)) {
        return Err("not symmetric");
    }
    let b = 0.5 * (b + b2);
    let det = a * d - b * b;
    if !(a > 0.0 && d > 0.0 && det > 1e-12 * a * d) {
        return Err("not positive definite");
    }
    Ok(Matrix2::new(d, -b, -b, a) / det)
}

/// Checks every observation: count, finite pixel, valid covariance and camera.
fn check_observations<'c>(
    n: usize,
    obs: &impl Fn(usize) -> Observation<'c>,
    options: &TriangulationOptions,
    cameras: CameraCheck,
) -> Result<(), TriangulationError> {
    let need = if options.plane.is_some() { 1 } else { 2 };
    if n < need {
        return Err(TriangulationError::TooFewObservations { got: n, need });
    }
    for i in 0..n {
        let o = obs(i);
        if !o.pixel.iter().all(|v| v.is_finite()) {
            return Err(TriangulationError::NonFinite {
                observation: i,
                what: "pixel",
            });
        }
        if let Err(reason) = information(&o.covariance, options.sigma_px) {
            return Err(if reason == "not finite" {
                TriangulationError::NonFinite {
                    observation: i,
                    what: "covariance",
                }
            } else {
                TriangulationError::InvalidCovariance {
                    observation: i,
                    reason,
                }
            });
        }
        if cameras == CameraCheck::Validate {
            o.camera
                .validate()
                .map_err(|error| TriangulationError::InvalidCamera {
                    observation: i,
                    error,
                })?;
        }
    }
    Ok(())
}

/// The two equations of eq. (31) for one observation as `(coefficients, right-hand side)`,
/// `coefficients . P = rhs`, in the paper's scale.
fn raw_rows(o: &Observation<'_>) -> [(Vector3<f64>, f64); 2] {
    let cam = o.camera;
    let ideal = cam.undistort_pixel(&o.pixel);
    let r = &cam.rotation;
    let r1 = Vector3::new(r[(0, 0)], r[(0, 1)], r[(0, 2)]);
    let r2 = Vector3::new(r[(1, 0)], r[(1, 1)], r[(1, 2)]);
    let r3 = Vector3::new(r[(2, 0)], r[(2, 1)], r[(2, 2)]);
    let t = &cam.translation;
    [
        (r3 * ideal.x - r1 * cam.f, cam.f * t.x - ideal.x * t.z),
        (r3 * ideal.y - r2 * cam.f, cam.f * t.y - ideal.y * t.z),
    ]
}

/// Unit direction of the back-projected ray in the world frame.
fn ray_direction(o: &Observation<'_>) -> Vector3<f64> {
    let ideal = o.camera.undistort_pixel(&o.pixel);
    (o.camera.rotation.transpose() * Vector3::new(ideal.x, ideal.y, o.camera.f)).normalize()
}

/// Angle between two unit vectors, accurate near 0.
fn angle_between(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    atan2(a.cross(b).norm(), a.dot(b))
}

/// Checks that the rays determine the point: some pair of rays at least the minimum angle
/// apart, or (with a plane) some ray meeting the plane at least at that angle.
fn check_geometry<'c>(
    n: usize,
    obs: &impl Fn(usize) -> Observation<'c>,
    options: &TriangulationOptions,
    plane_normal: Option<&Vector3<f64>>,
) -> Result<(), TriangulationError> {
    let min = options.min_ray_angle_rad;
    let mut best_pair: f64 = 0.0;
    'outer: for i in 0..n {
        let di = ray_direction(&obs(i));
        for j in (i + 1)..n {
            best_pair = best_pair.max(angle_between(&di, &ray_direction(&obs(j))));
            if best_pair >= min && plane_normal.is_none() {
                break 'outer;
            }
        }
    }
    match plane_normal {
        None => {
            if best_pair >= min {
                Ok(())
            } else {
                Err(TriangulationError::NearParallelRays {
                    angle_deg: best_pair / DEG,
                    min_deg: min / DEG,
                })
            }
        }
        Some(nrm) => {
            if n >= 2 && best_pair >= min {
                return Ok(());
            }
            let mut best: f64 = 0.0;
            for i in 0..n {
                let d = ray_direction(&obs(i));
                best = best.max(atan2(abs(d.dot(nrm)), d.cross(nrm).norm()));
            }
            if best >= min {
                Ok(())
            } else {
                Err(TriangulationError::RayParallelToPlane {
                    angle_deg: best / DEG,
                    min_deg: min / DEG,
                })
            }
        }
    }
}

fn to_array3(m: &Matrix3<f64>) -> [[f64; 3]; 3] {
    [
        [m[(0, 0)], m[(0, 1)], m[(0, 2)]],
        [m[(1, 0)], m[(1, 1)], m[(1, 2)]],
        [m[(2, 0)], m[(2, 1)], m[(2, 2)]],
    ]
}

fn from_array3(a: &[[f64; 3]; 3]) -> Matrix3<f64> {
    Matrix3::new(
        a[0][0], a[0][1], a[0][2], a[1][0], a[1][1], a[1][2], a[2][0], a[2][1], a[2][2],
    )
}

/// Solves `h x = g` (3x3 SPD).
fn solve3(h: &Matrix3<f64>, g: &Vector3<f64>) -> Result<Vector3<f64>, TriangulationError> {
    Spd3::new(&to_array3(h))
        .map(|f| Vector3::from(f.solve(&[g.x, g.y, g.z])))
        .ok_or(TriangulationError::Singular)
}

/// Solves `h x = g` (2x2 SPD).
fn solve2(h: &Matrix2<f64>, g: &Vector2<f64>) -> Result<Vector2<f64>, TriangulationError> {
    let a = [[h[(0, 0)], h[(0, 1)]], [h[(1, 0)], h[(1, 1)]]];
    solve_spd(&a, &[g.x, g.y])
        .map(Vector2::from)
        .ok_or(TriangulationError::Singular)
}

/// The linear solution (eqs. 31-33), with the plane constraint if `basis` is given. The inputs
/// must have been checked.
fn linear_solve<'c>(
    n: usize,
    obs: &impl Fn(usize) -> Observation<'c>,
    weighting: LinearWeighting,
    basis: Option<&(Vector3<f64>, Matrix3x2<f64>, Vector3<f64>)>,
) -> Result<Vector3<f64>, TriangulationError> {
    // Reference point: the plane's point, else the mean optical centre.
    let mut x = match basis {
        Some((_, _, p0)) => *p0,
        None => {
            let mut c = Vector3::zeros();
            for i in 0..n {
                c += obs(i).camera.centre_in_world();
            }
            c / n as f64
        }
    };
    // Two passes: the second solves for the correction relative to the first solution.
    for _ in 0..2 {
        let mut m = Matrix3::<f64>::zeros();
        let mut v = Vector3::<f64>::zeros();
        for i in 0..n {
            for (a, rhs) in raw_rows(&obs(i)) {
                let s = match weighting {
                    LinearWeighting::UnitRows => {
                        let len = a.norm();
                        if !positive_finite(len) {
                            return Err(TriangulationError::Singular);
                        }
                        1.0 / len
                    }
                    LinearWeighting::Paper => 1.0,
                };
                let a = a * s;
                let res = rhs * s - a.dot(&x);
                m += a * a.transpose();
                v += a * res;
            }
        }
        let dx = match basis {
            None => solve3(&m, &v)?,
            Some((_, e, _)) => {
                let du = solve2(&(e.transpose() * m * e), &(e.transpose() * v))?;
                e * du
            }
        };
        x += dx;
    }
    if !x.iter().all(|v| v.is_finite()) {
        return Err(TriangulationError::Singular);
    }
    for i in 0..n {
        let depth = obs(i).camera.world_to_camera(&x).z;
        if !positive_finite(depth) {
            return Err(TriangulationError::PointBehindCamera {
                observation: i,
                depth_mm: depth,
            });
        }
    }
    Ok(x)
}

/// Normal equations of the reprojection error at a point.
struct Evaluation {
    /// `sum J^T W J` (3x3, world coordinates).
    h: Matrix3<f64>,
    /// `sum J^T W r`.
    g: Vector3<f64>,
    /// `sum r^T W r`.
    cost: f64,
    /// `sum |r|^2` (px^2).
    sum_sq_px: f64,
}

fn evaluate<'c>(
    n: usize,
    obs: &impl Fn(usize) -> Observation<'c>,
    sigma_px: f64,
    p: &Vector3<f64>,
) -> Result<Evaluation, TriangulationError> {
    let mut ev = Evaluation {
        h: Matrix3::zeros(),
        g: Vector3::zeros(),
        cost: 0.0,
        sum_sq_px: 0.0,
    };
    for i in 0..n {
        let o = obs(i);
        let w = information(&o.covariance, sigma_px).map_err(|reason| {
            TriangulationError::InvalidCovariance {
                observation: i,
                reason,
            }
        })?;
        let pc = o.camera.world_to_camera(p);
        if !positive_finite(pc.z) {
            return Err(TriangulationError::PointBehindCamera {
                observation: i,
                depth_mm: pc.z,
            });
        }
        let pj = o
            .camera
            .project_with_jacobian(&pc)
            .map_err(|error| match error {
                CameraError::BehindCamera { depth_mm } => TriangulationError::PointBehindCamera {
                    observation: i,
                    depth_mm,
                },
                error => TriangulationError::Projection {
                    observation: i,
                    error,
                },
            })?;
        let r = o.pixel - pj.pixel;
        let j = pj.d_camera_point * o.camera.rotation;
        let jtw = j.transpose() * w;
        ev.h += jtw * j;
        ev.g += jtw * r;
        ev.cost += r.dot(&(w * r));
        ev.sum_sq_px += r.norm_squared();
    }
    Ok(ev)
}

/// Gauss-Newton from the linear solution. Inputs must have been checked.
fn optimal_solve<'c>(
    n: usize,
    obs: &impl Fn(usize) -> Observation<'c>,
    options: &TriangulationOptions,
    basis: Option<&(Vector3<f64>, Matrix3x2<f64>, Vector3<f64>)>,
) -> Result<Triangulated, TriangulationError> {
    let sigma = options.sigma_px;
    let mut p = linear_solve(n, obs, options.linear_weighting, basis)?;
    let mut ev = evaluate(n, obs, sigma, &p)?;
    let rms = |ev: &Evaluation| sqrt(ev.sum_sq_px / n as f64);
    let mut iterations = 0;
    let mut converged = false;
    let mut step_sigma = f64::INFINITY;
    while iterations < options.max_iterations {
        let delta = match basis {
            None => solve3(&ev.h, &ev.g)?,
            Some((_, e, _)) => e * solve2(&(e.transpose() * ev.h * e), &(e.transpose() * ev.g))?,
        };
        step_sigma = sqrt(delta.dot(&(ev.h * delta)).max(0.0));
        iterations += 1;
        // Backtracking: accept the largest of 1, 1/2, 1/4, ... that does not raise the cost by
        // more than its rounding noise. Near the minimum a step's decrease (`step_sigma^2`) is
        // far below that noise (pixel rounding ~1e-13 px against residuals ~0.1 px makes the
        // cost's relative noise ~1e-12), and comparing costs alone would stall there. An
        // increase of 1e-9 (1 + cost) corresponds to a step of ~3e-5 standard deviations.
        let slack = 1e-9 * (1.0 + ev.cost);
        let mut t = 1.0;
        let mut accepted = false;
        for _ in 0..12 {
            let trial = p + delta * t;
            if let Ok(e) = evaluate(n, obs, sigma, &trial)
                && e.cost <= ev.cost + slack
            {
                p = trial;
                ev = e;
                accepted = true;
                break;
            }
            t *= 0.5;
        }
        if !accepted {
            // No step lowers the cost: at the minimum to rounding, unless the step was large.
            converged = step_sigma <= 1e-6;
            break;
        }
        if step_sigma <= options.tolerance {
            converged = true;
            break;
        }
    }
    if !converged {
        return Err(TriangulationError::NotConverged {
            iterations,
            rms_px: rms(&ev),
            step_sigma,
        });
    }
    let covariance = match basis {
        None => from_array3(&invert_spd(&to_array3(&ev.h)).ok_or(TriangulationError::Singular)?),
        Some((_, e, _)) => {
            let h2 = e.transpose() * ev.h * e;
            let a = [[h2[(0, 0)], h2[(0, 1)]], [h2[(1, 0)], h2[(1, 1)]]];
            let inv = invert_spd(&a).ok_or(TriangulationError::Singular)?;
            let inv = Matrix2::new(inv[0][0], inv[0][1], inv[1][0], inv[1][1]);
            e * inv * e.transpose()
        }
    };
    Ok(Triangulated {
        point: p,
        covariance,
        rms_px: rms(&ev),
        chi2: ev.cost,
        iterations,
    })
}

/// Plane basis `(unit normal, E, point)` from the options.
#[allow(clippy::type_complexity)]
fn plane_basis(
    options: &TriangulationOptions,
) -> Result<Option<(Vector3<f64>, Matrix3x2<f64>, Vector3<f64>)>, TriangulationError> {
    match &options.plane {
        None => Ok(None),
        Some(plane) => {
            let (n, e) = plane.basis()?;
            Ok(Some((n, e, plane.point)))
        }
    }
}

fn linear_impl<'c>(
    n: usize,
    obs: &impl Fn(usize) -> Observation<'c>,
    options: &TriangulationOptions,
    cameras: CameraCheck,
) -> Result<Vector3<f64>, TriangulationError> {
    options.validate()?;
    check_observations(n, obs, options, cameras)?;
    let basis = plane_basis(options)?;
    check_geometry(n, obs, options, basis.as_ref().map(|b| &b.0))?;
    linear_solve(n, obs, options.linear_weighting, basis.as_ref())
}

fn optimal_impl<'c>(
    n: usize,
    obs: &impl Fn(usize) -> Observation<'c>,
    options: &TriangulationOptions,
    cameras: CameraCheck,
) -> Result<Triangulated, TriangulationError> {
    check_observations(n, obs, options, cameras)?;
    let basis = plane_basis(options)?;
    check_geometry(n, obs, options, basis.as_ref().map(|b| &b.0))?;
    optimal_solve(n, obs, options, basis.as_ref())
}

// ---------------------------------------------------------------------------------------------
// Public API.

/// The two linear equations of eq. (31) for one observation, in the paper's form
/// `a x + b y + c z + d = 0`: rows `[a, b, c, d]`, the first from `Xu`, the second from `Yu`,
/// with `(a, b, c) = Xu r3 - f r1` (resp. `Yu r3 - f r2`) and `d = Xu Tz - f Tx` (resp.
/// `Yu Tz - f Ty`); unscaled. Errors name the observation as index 0.
pub fn linear_equations(
    observation: &Observation<'_>,
) -> Result<[[f64; 4]; 2], TriangulationError> {
    if !observation.pixel.iter().all(|v| v.is_finite()) {
        return Err(TriangulationError::NonFinite {
            observation: 0,
            what: "pixel",
        });
    }
    observation
        .camera
        .validate()
        .map_err(|error| TriangulationError::InvalidCamera {
            observation: 0,
            error,
        })?;
    let rows = raw_rows(observation);
    Ok(rows.map(|(a, rhs)| [a.x, a.y, a.z, -rhs]))
}

/// Linear triangulation (eqs. 31-33) with the default options: unit-row weighting, no plane,
/// rays at least 0.5 deg apart. Needs two or more observations.
pub fn triangulate_linear(
    observations: &[Observation<'_>],
) -> Result<Vector3<f64>, TriangulationError> {
    triangulate_linear_with(observations, &TriangulationOptions::default())
}

/// Linear triangulation (eqs. 31-33) honouring `options.plane`, `options.min_ray_angle_rad`
/// and `options.linear_weighting` (the other options concern the optimal method).
pub fn triangulate_linear_with(
    observations: &[Observation<'_>],
    options: &TriangulationOptions,
) -> Result<Vector3<f64>, TriangulationError> {
    linear_impl(
        observations.len(),
        &|i| observations[i],
        options,
        CameraCheck::Validate,
    )
}

/// Optimal (maximum-likelihood) triangulation: minimises the covariance-weighted reprojection
/// error in pixels, optionally on `options.plane`, and reports the point's covariance.
pub fn triangulate_optimal(
    observations: &[Observation<'_>],
    options: &TriangulationOptions,
) -> Result<Triangulated, TriangulationError> {
    options.validate()?;
    optimal_impl(
        observations.len(),
        &|i| observations[i],
        options,
        CameraCheck::Validate,
    )
}

/// Per-spot outcome of the batch: the fit's statistics, or why the spot failed.
pub type SpotStatus = Result<SpotInfo, TriangulationError>;

/// Statistics of one spot's fit in the batch.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SpotInfo {
    /// RMS reprojection distance (px).
    pub rms_px: f64,
    /// Weighted cost (see [`Triangulated::chi2`]).
    pub chi2: f64,
    /// Gauss-Newton iterations.
    pub iterations: u32,
}

/// Summary of a batch.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct BatchSummary {
    /// Number of spots.
    pub spots: usize,
    /// Spots solved.
    pub solved: usize,
    /// Spots that failed (their outputs are NaN).
    pub failed: usize,
    /// The first failed spot and its error.
    pub first_failure: Option<(usize, TriangulationError)>,
    /// Largest RMS reprojection distance over the solved spots (px).
    pub max_rms_px: f64,
    /// Largest iteration count over the solved spots.
    pub max_iterations: u32,
}

/// A batch's count of failed spots, and the first of them with its error.
fn count_failure(
    failed: &mut usize,
    first: &mut Option<(usize, TriangulationError)>,
    spot: usize,
    error: TriangulationError,
) {
    *failed += 1;
    first.get_or_insert((spot, error));
}

/// The checks of a batch's inputs as a whole, in this order: the options, enough cameras, the
/// lengths `(name, length if given, expected)`, every camera.
fn check_batch(
    cameras: &[Camera],
    options: &TriangulationOptions,
    lengths: &[(&'static str, Option<usize>, usize)],
) -> Result<(), TriangulationError> {
    options.validate()?;
    let nc = cameras.len();
    let need = if options.plane.is_some() { 1 } else { 2 };
    if nc < need {
        return Err(TriangulationError::TooFewObservations { got: nc, need });
    }
    for &(what, got, expected) in lengths {
        if let Some(got) = got
            && got != expected
        {
            return Err(TriangulationError::LengthMismatch {
                what,
                got,
                expected,
            });
        }
    }
    for (i, cam) in cameras.iter().enumerate() {
        cam.validate()
            .map_err(|error| TriangulationError::InvalidCamera {
                observation: i,
                error,
            })?;
    }
    Ok(())
}

/// Optimal triangulation of many spots seen by the same cameras, into caller-provided slices;
/// no heap allocation.
///
/// Layout, spot-major: `pixels[s * cameras.len() + c]` is spot `s` in camera `c`, and so is
/// `pixel_covariances` (px^2, `None` for the isotropic `options.sigma_px`). `points` has one
/// entry per spot and fixes the number of spots; `covariances` and, if given, `status` have
/// the same length. Problems with the inputs as a whole (lengths, cameras, options) are returned
/// as an error before anything is written; a spot that fails does not stop the batch: its point
/// and covariance are set to NaN, its status holds the error, and the summary counts it.
pub fn triangulate_batch(
    cameras: &[Camera],
    pixels: &[[f64; 2]],
    pixel_covariances: Option<&[[[f64; 2]; 2]]>,
    options: &TriangulationOptions,
    points: &mut [[f64; 3]],
    covariances: &mut [[[f64; 3]; 3]],
    mut status: Option<&mut [SpotStatus]>,
) -> Result<BatchSummary, TriangulationError> {
    let nc = cameras.len();
    let spots = points.len();
    let expected = spots.saturating_mul(nc);
    check_batch(
        cameras,
        options,
        &[
            ("pixels", Some(pixels.len()), expected),
            (
                "pixel_covariances",
                pixel_covariances.map(<[_]>::len),
                expected,
            ),
            ("covariances", Some(covariances.len()), spots),
            ("status", status.as_deref().map(<[_]>::len), spots),
        ],
    )?;
    let mut summary = BatchSummary {
        spots,
        solved: 0,
        failed: 0,
        first_failure: None,
        max_rms_px: 0.0,
        max_iterations: 0,
    };
    for s in 0..spots {
        let base = s * nc;
        let obs = |c: usize| {
            let px = pixels[base + c];
            Observation {
                camera: &cameras[c],
                pixel: Vector2::new(px[0], px[1]),
                covariance: pixel_covariances.map(|pc| {
                    let m = pc[base + c];
                    Matrix2::new(m[0][0], m[0][1], m[1][0], m[1][1])
                }),
            }
        };
        let outcome = optimal_impl(nc, &obs, options, CameraCheck::Trusted);
        let st = match outcome {
            Ok(t) => {
                points[s] = [t.point.x, t.point.y, t.point.z];
                covariances[s] = to_array3(&t.covariance);
                summary.solved += 1;
                summary.max_rms_px = summary.max_rms_px.max(t.rms_px);
                summary.max_iterations = summary.max_iterations.max(t.iterations);
                Ok(SpotInfo {
                    rms_px: t.rms_px,
                    chi2: t.chi2,
                    iterations: t.iterations,
                })
            }
            Err(e) => {
                points[s] = [f64::NAN; 3];
                covariances[s] = [[f64::NAN; 3]; 3];
                count_failure(&mut summary.failed, &mut summary.first_failure, s, e);
                Err(e)
            }
        };
        if let Some(out) = status.as_deref_mut() {
            out[s] = st;
        }
    }
    Ok(summary)
}

/// The outputs of [`triangulate_batch_vec`].
#[cfg(feature = "alloc")]
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct BatchResult {
    /// One point per spot (NaN for failed spots).
    pub points: alloc::vec::Vec<[f64; 3]>,
    /// One covariance per spot (NaN for failed spots).
    pub covariances: alloc::vec::Vec<[[f64; 3]; 3]>,
    /// One status per spot.
    pub status: alloc::vec::Vec<SpotStatus>,
    /// The summary.
    pub summary: BatchSummary,
}

/// [`triangulate_batch`] returning owned vectors; the number of spots is
/// `pixels.len() / cameras.len()`.
#[cfg(feature = "alloc")]
pub fn triangulate_batch_vec(
    cameras: &[Camera],
    pixels: &[[f64; 2]],
    pixel_covariances: Option<&[[[f64; 2]; 2]]>,
    options: &TriangulationOptions,
) -> Result<BatchResult, TriangulationError> {
    use alloc::vec;
    let nc = cameras.len();
    let need = if options.plane.is_some() { 1 } else { 2 };
    if nc < need {
        return Err(TriangulationError::TooFewObservations { got: nc, need });
    }
    let spots = pixels.len() / nc;
    if spots * nc != pixels.len() {
        return Err(TriangulationError::LengthMismatch {
            what: "pixels",
            got: pixels.len(),
            expected: (spots + 1) * nc,
        });
    }
    let mut points = vec![[0.0; 3]; spots];
    let mut covariances = vec![[[0.0; 3]; 3]; spots];
    let mut status = vec![Err(TriangulationError::Singular); spots];
    let summary = triangulate_batch(
        cameras,
        pixels,
        pixel_covariances,
        options,
        &mut points,
        &mut covariances,
        Some(&mut status),
    )?;
    Ok(BatchResult {
        points,
        covariances,
        status,
        summary,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::Sensor;
    use std::string::ToString;

    /// A camera at `centre` looking at `target` (camera z forward, x right, y down, world z
    /// up), 1280 x 1024 px of 12 um, f = 12 mm.
    fn camera(centre: Vector3<f64>, target: Vector3<f64>, kappa1: f64) -> Camera {
        let z = (target - centre).normalize();
        let x = z.cross(&Vector3::z()).normalize();
        let y = z.cross(&x);
        let rotation = Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()]);
        Camera {
            sensor: Sensor {
                ncx: 1280.0,
                nfx: 1280.0,
                dx: 0.012,
                dy: 0.012,
                width: 1280,
                height: 1024,
            },
            f: 12.0,
            kappa1,
            cx: 641.0,
            cy: 509.0,
            sx: 1.0001,
            rotation,
            translation: -(rotation * centre),
        }
    }

    /// Cameras 1 and 2 of the rig, beside screen 1 (x = -3500) looking at screen 2 (x = 3500).
    fn pair() -> [Camera; 2] {
        [
            camera(
                Vector3::new(-3300.0, 2500.0, 800.0),
                Vector3::new(3500.0, 480.0, 3000.0),
                -4e-4,
            ),
            camera(
                Vector3::new(-3300.0, -2500.0, 500.0),
                Vector3::new(3500.0, -490.0, 3000.0),
                -7e-4,
            ),
        ]
    }

    fn spot() -> Vector3<f64> {
        Vector3::new(3500.0, 1234.5, 3987.6)
    }

    fn screen2() -> Plane {
        Plane::new(Vector3::new(3500.0, 0.0, 0.0), Vector3::new(-2.0, 0.0, 0.0))
    }

    fn observe<'a>(cams: &'a [Camera; 2], p: &Vector3<f64>) -> [Observation<'a>; 2] {
        [
            Observation::new(&cams[0], cams[0].project(p).unwrap()),
            Observation::new(&cams[1], cams[1].project(p).unwrap()),
        ]
    }

    #[test]
    fn plane_basis_is_orthonormal_and_right_handed() {
        for normal in [
            Vector3::new(-2.0, 0.0, 0.0),
            Vector3::new(0.0, 3.0, 0.0),
            Vector3::new(0.0, 0.0, -1.0),
            Vector3::new(1.0, 2.0, -3.0),
        ] {
            let (n, e) = Plane::new(Vector3::zeros(), normal).basis().unwrap();
            let (e1, e2) = (e.column(0).into_owned(), e.column(1).into_owned());
            assert!((n.norm() - 1.0).abs() < 1e-15 && (n - normal.normalize()).norm() < 1e-15);
            assert!((e1.norm() - 1.0).abs() < 1e-15 && (e2.norm() - 1.0).abs() < 1e-15);
            assert!(e1.dot(&e2).abs() < 1e-15 && e1.dot(&n).abs() < 1e-15);
            assert!((e1.cross(&e2) - n).norm() < 1e-15);
        }
        let plane = screen2();
        assert!((plane.signed_distance(&Vector3::new(3000.0, 5.0, 7.0)) - 500.0).abs() < 1e-12);
    }

    #[test]
    fn covariance_information_is_the_inverse() {
        let c = Matrix2::new(0.04, 0.01, 0.01, 0.02);
        let w = information(&Some(c), 0.1).unwrap();
        assert!((w * c - Matrix2::identity()).norm() < 1e-12);
        assert_eq!(information(&None, 0.5).unwrap(), Matrix2::identity() * 4.0);
        assert_eq!(
            information(&Some(Matrix2::new(1.0, 0.5, 0.4, 1.0)), 0.1),
            Err("not symmetric")
        );
        assert_eq!(
            information(&Some(Matrix2::new(1.0, 2.0, 2.0, 1.0)), 0.1),
            Err("not positive definite")
        );
    }

    #[test]
    fn linear_equations_are_the_papers_eq_31() {
        let cams = pair();
        let p = spot();
        let obs = observe(&cams, &p);
        for o in &obs {
            let rows = linear_equations(o).unwrap();
            let cam = o.camera;
            let u = cam.undistort_pixel(&o.pixel);
            let r = cam.rotation;
            for (k, row) in rows.iter().enumerate() {
                let xu = if k == 0 { u.x } else { u.y };
                // (Xu r3 - f r_k) . P + (Xu Tz - f T_k) = 0
                for j in 0..3 {
                    assert_eq!(row[j], r[(2, j)] * xu - r[(k, j)] * cam.f);
                }
                assert_eq!(
                    row[3],
                    -(cam.f * cam.translation[k] - xu * cam.translation.z)
                );
                let lhs = row[0] * p.x + row[1] * p.y + row[2] * p.z + row[3];
                let scale = row[..3].iter().map(|v| v.abs()).sum::<f64>() * p.norm();
                assert!(lhs.abs() < 1e-13 * scale, "{lhs}");
            }
        }
    }

    #[test]
    fn noise_free_spot_is_recovered_by_every_method() {
        let cams = pair();
        let p = spot();
        let obs = observe(&cams, &p);
        let lin = triangulate_linear(&obs).unwrap();
        assert!((lin - p).norm() < 1e-9, "{}", (lin - p).norm());
        let paper = triangulate_linear_with(
            &obs,
            &TriangulationOptions {
                linear_weighting: LinearWeighting::Paper,
                ..Default::default()
            },
        )
        .unwrap();
        assert!((paper - p).norm() < 1e-9);
        let opt = triangulate_optimal(&obs, &TriangulationOptions::default()).unwrap();
        assert!((opt.point - p).norm() < 1e-9);
        assert!(opt.rms_px < 1e-9 && opt.chi2 < 1e-15);
        let plane = TriangulationOptions {
            plane: Some(screen2()),
            ..Default::default()
        };
        let on = triangulate_optimal(&obs, &plane).unwrap();
        assert!((on.point - p).norm() < 1e-9);
        // The plane-constrained covariance has no component along the normal.
        assert!((on.covariance * Vector3::x()).norm() < 1e-12 * on.covariance.norm());
        assert!(on.covariance[(1, 1)] > 0.0 && on.covariance[(2, 2)] > 0.0);
        // One camera suffices on the plane.
        let one = triangulate_optimal(&obs[..1], &plane).unwrap();
        assert!((one.point - p).norm() < 1e-9);
        let one_lin = triangulate_linear_with(&obs[1..], &plane).unwrap();
        assert!((one_lin - p).norm() < 1e-9);
    }

    #[test]
    fn covariance_scales_with_the_pixel_variance() {
        let cams = pair();
        let obs = observe(&cams, &spot());
        let a = triangulate_optimal(&obs, &TriangulationOptions::default()).unwrap();
        let b = triangulate_optimal(
            &obs,
            &TriangulationOptions {
                sigma_px: 0.2,
                ..Default::default()
            },
        )
        .unwrap();
        assert!((b.covariance - a.covariance * 4.0).norm() < 1e-9 * b.covariance.norm());
        // An explicit isotropic covariance is the same as sigma_px.
        let explicit = obs.map(|o| o.with_covariance(Matrix2::identity() * 0.04));
        let c = triangulate_optimal(&explicit, &TriangulationOptions::default()).unwrap();
        assert!((c.covariance - b.covariance).norm() < 1e-12 * b.covariance.norm());
        // Symmetric positive definite, and a plausible size: ~1 mm at 7 m for 0.1 px.
        let s = a.std_mm();
        assert!(s.iter().all(|v| *v > 0.1 && *v < 5.0), "{s}");
        assert!((a.covariance - a.covariance.transpose()).norm() < 1e-12 * a.covariance.norm());
    }

    fn err(r: Result<Triangulated, TriangulationError>) -> TriangulationError {
        r.unwrap_err()
    }

    #[test]
    fn every_error_variant() {
        let cams = pair();
        let p = spot();
        let obs = observe(&cams, &p);
        let opts = TriangulationOptions::default();
        let on_plane = TriangulationOptions {
            plane: Some(screen2()),
            ..opts
        };

        // Too few observations.
        assert_eq!(
            err(triangulate_optimal(&obs[..1], &opts)),
            TriangulationError::TooFewObservations { got: 1, need: 2 }
        );
        assert_eq!(
            triangulate_linear(&[]).unwrap_err(),
            TriangulationError::TooFewObservations { got: 0, need: 2 }
        );
        assert_eq!(
            err(triangulate_optimal(&[], &on_plane)),
            TriangulationError::TooFewObservations { got: 0, need: 1 }
        );

        // Non-finite pixel and covariance.
        let mut bad = obs;
        bad[1].pixel.y = f64::NAN;
        assert_eq!(
            err(triangulate_optimal(&bad, &opts)),
            TriangulationError::NonFinite {
                observation: 1,
                what: "pixel"
            }
        );
        assert_eq!(
            linear_equations(&bad[1]).unwrap_err(),
            TriangulationError::NonFinite {
                observation: 0,
                what: "pixel"
            }
        );
        let mut bad = obs;
        bad[0].covariance = Some(Matrix2::new(f64::INFINITY, 0.0, 0.0, 1.0));
        assert_eq!(
            err(triangulate_optimal(&bad, &opts)),
            TriangulationError::NonFinite {
                observation: 0,
                what: "covariance"
            }
        );

        // Invalid covariance.
        let mut bad = obs;
        bad[1].covariance = Some(Matrix2::new(0.01, 0.0, 0.0, -0.01));
        let e = err(triangulate_optimal(&bad, &opts));
        assert_eq!(
            e,
            TriangulationError::InvalidCovariance {
                observation: 1,
                reason: "not positive definite"
            }
        );
        assert!(e.to_string().contains("positive-definite 2x2"), "{e}");

        // Invalid camera.
        let mut broken = cams[1];
        broken.f = f64::NAN;
        let bad = [obs[0], Observation::new(&broken, obs[1].pixel)];
        assert!(matches!(
            err(triangulate_optimal(&bad, &opts)),
            TriangulationError::InvalidCamera {
                observation: 1,
                error: CameraError::InvalidParameter { field: "f", .. }
            }
        ));

        // Invalid options.
        for (o, name) in [
            (
                TriangulationOptions {
                    sigma_px: 0.0,
                    ..opts
                },
                "sigma_px",
            ),
            (
                TriangulationOptions {
                    sigma_px: f64::NAN,
                    ..opts
                },
                "sigma_px",
            ),
            (
                TriangulationOptions {
                    min_ray_angle_rad: -1.0,
                    ..opts
                },
                "min_ray_angle_rad",
            ),
            (
                TriangulationOptions {
                    max_iterations: 0,
                    ..opts
                },
                "max_iterations",
            ),
            (
                TriangulationOptions {
                    tolerance: 0.0,
                    ..opts
                },
                "tolerance",
            ),
            (
                TriangulationOptions {
                    plane: Some(Plane::new(Vector3::zeros(), Vector3::zeros())),
                    ..opts
                },
                "plane",
            ),
            (
                TriangulationOptions {
                    plane: Some(Plane::new(Vector3::new(f64::NAN, 0.0, 0.0), Vector3::x())),
                    ..opts
                },
                "plane",
            ),
        ] {
            match err(triangulate_optimal(&obs, &o)) {
                TriangulationError::InvalidOption { name: got, .. } => assert_eq!(got, name),
                e => panic!("{name}: {e}"),
            }
        }

        // Behind the cameras: the pixels of a point behind both cameras (imaged through its
        // mirror image in each camera) define rays whose lines cross behind them.
        let behind = Vector3::new(-12000.0, 0.0, -1500.0);
        let mirrored = |cam: &Camera| {
            let pc = cam.world_to_camera(&behind);
            cam.project_camera_point(&-pc).unwrap()
        };
        let bad = [
            Observation::new(&cams[0], mirrored(&cams[0])),
            Observation::new(&cams[1], mirrored(&cams[1])),
        ];
        for e in [
            triangulate_linear(&bad).unwrap_err(),
            err(triangulate_optimal(&bad, &opts)),
        ] {
            match e {
                TriangulationError::PointBehindCamera {
                    observation: 0,
                    depth_mm,
                } => {
                    assert!(depth_mm < 0.0)
                }
                e => panic!("{e}"),
            }
        }

        // Near-parallel rays: a second camera 1 mm beside the first.
        let beside = camera(
            Vector3::new(-3300.0, 2501.0, 800.0),
            Vector3::new(3500.0, 480.0, 3000.0),
            -4e-4,
        );
        let bad = [
            obs[0],
            Observation::new(&beside, beside.project(&p).unwrap()),
        ];
        match err(triangulate_optimal(&bad, &opts)) {
            TriangulationError::NearParallelRays { angle_deg, min_deg } => {
                assert!(angle_deg > 0.0 && angle_deg < 0.02, "{angle_deg}");
                assert!((min_deg - 0.5).abs() < 1e-12);
            }
            e => panic!("{e}"),
        }
        // The plane constraint rescues it.
        let rescued = triangulate_optimal(&bad, &on_plane).unwrap();
        assert!((rescued.point - p).norm() < 1e-9);

        // A ray grazing the plane: one camera, plane containing (nearly) its ray.
        let ray = cams[0].back_project(&obs[0].pixel);
        let normal = ray.direction.cross(&Vector3::z()).normalize();
        let grazing = TriangulationOptions {
            plane: Some(Plane::new(p, normal)),
            ..opts
        };
        match err(triangulate_optimal(&obs[..1], &grazing)) {
            TriangulationError::RayParallelToPlane { angle_deg, .. } => assert!(angle_deg < 1e-6),
            e => panic!("{e}"),
        }

        // Singular: the same observation twice with the ray-angle check switched off.
        let dup = [obs[0], obs[0]];
        let no_check = TriangulationOptions {
            min_ray_angle_rad: 0.0,
            ..opts
        };
        assert_eq!(
            err(triangulate_optimal(&dup, &no_check)),
            TriangulationError::Singular
        );
        assert_eq!(
            triangulate_linear_with(&dup, &no_check).unwrap_err(),
            TriangulationError::Singular
        );

        // Not converged: inconsistent pixels and a single iteration.
        let mut noisy = obs;
        noisy[0].pixel += Vector2::new(6.0, -4.0);
        let one = TriangulationOptions {
            max_iterations: 1,
            ..opts
        };
        match err(triangulate_optimal(&noisy, &one)) {
            TriangulationError::NotConverged {
                iterations: 1,
                rms_px,
                step_sigma,
            } => {
                assert!(rms_px > 1.0 && step_sigma > 1e-9, "{rms_px} {step_sigma}");
            }
            e => panic!("{e}"),
        }
        assert!(triangulate_optimal(&noisy, &opts).is_ok());

        // Projection: a strongly distorted camera (valid only within ~24 deg of its axis)
        // beside two ordinary ones that see a spot ~28 deg off its axis. The distorted camera's
        // pixel is the one of largest ideal radius towards the spot; the solution, pulled
        // towards the ordinary cameras' rays, lies outside its lens model's field.
        let fisheye = Camera {
            kappa1: -5e-3,
            ..cams[0]
        };
        let corner = Vector3::new(3500.0, 3400.0, 5800.0);
        let toward = cams[0].world_to_camera(&corner);
        let dir = Vector2::new(toward.x, toward.y).normalize();
        let rd_max = 1.0 / sqrt(-3.0 * fisheye.kappa1);
        let bad = [
            Observation::new(&fisheye, fisheye.sensor_to_pixel(&(dir * rd_max))),
            Observation::new(&cams[0], cams[0].project(&corner).unwrap()),
            Observation::new(&cams[1], cams[1].project(&corner).unwrap()),
        ];
        assert!(fisheye.project(&corner).is_err());
        match err(triangulate_optimal(&bad, &opts)) {
            TriangulationError::Projection {
                observation: 0,
                error,
            } => {
                assert!(
                    matches!(error, CameraError::OutsideDistortionRange { .. }),
                    "{error}"
                )
            }
            e => panic!("{e}"),
        }

        // Length mismatches in the batch.
        let mut pts = [[0.0; 3]; 2];
        let mut cov = [[[0.0; 3]; 3]; 2];
        let px = [[1.0, 2.0]; 3];
        assert_eq!(
            triangulate_batch(&cams, &px, None, &opts, &mut pts, &mut cov, None).unwrap_err(),
            TriangulationError::LengthMismatch {
                what: "pixels",
                got: 3,
                expected: 4
            }
        );
        let px = [[1.0, 2.0]; 4];
        assert_eq!(
            triangulate_batch(&cams, &px, None, &opts, &mut pts, &mut cov[..1], None).unwrap_err(),
            TriangulationError::LengthMismatch {
                what: "covariances",
                got: 1,
                expected: 2
            }
        );
        assert_eq!(
            triangulate_batch(
                &cams,
                &px,
                Some(&[[[1.0, 0.0], [0.0, 1.0]]; 3]),
                &opts,
                &mut pts,
                &mut cov,
                None
            )
            .unwrap_err(),
            TriangulationError::LengthMismatch {
                what: "pixel_covariances",
                got: 3,
                expected: 4
            }
        );
        let mut status = [Ok(SpotInfo {
            rms_px: 0.0,
            chi2: 0.0,
            iterations: 0,
        }); 1];
        assert_eq!(
            triangulate_batch(
                &cams,
                &px,
                None,
                &opts,
                &mut pts,
                &mut cov,
                Some(&mut status)
            )
            .unwrap_err(),
            TriangulationError::LengthMismatch {
                what: "status",
                got: 1,
                expected: 2
            }
        );
        assert_eq!(
            triangulate_batch_vec(&cams, &px[..3], None, &opts).unwrap_err(),
            TriangulationError::LengthMismatch {
                what: "pixels",
                got: 3,
                expected: 4
            }
        );
    }

    /// Cameras around the rig, all looking at screen 2: the first two are [`pair`].
    fn ring(n: usize) -> std::vec::Vec<Camera> {
        (0..n)
            .map(|i| match i {
                0 | 1 => pair()[i],
                _ => {
                    let a = i as f64 * 0.7;
                    camera(
                        Vector3::new(
                            -3300.0 + 150.0 * i as f64,
                            2600.0 * a.cos(),
                            900.0 + 400.0 * a.sin(),
                        ),
                        Vector3::new(3500.0, 100.0 * a.sin(), 3000.0),
                        -1e-4 * i as f64,
                    )
                }
            })
            .collect()
    }

    /// The batch against [`triangulate_linear_with`] spot by spot: same points to rounding,
    /// same errors.
    fn linear_batch_agrees(
        cams: &[Camera],
        options: &TriangulationOptions,
        pixels: &[[f64; 2]],
    ) -> std::vec::Vec<Result<(), TriangulationError>> {
        let nc = cams.len();
        let spots = pixels.len() / nc;
        let mut points = std::vec![[0.0; 3]; spots];
        let mut status = std::vec![Ok(()); spots];
        let summary =
            triangulate_linear_batch(cams, pixels, options, &mut points, Some(&mut status))
                .unwrap();
        let mut failed = 0;
        for s in 0..spots {
            let obs: std::vec::Vec<_> = (0..nc)
                .map(|c| Observation::new(&cams[c], Vector2::from(pixels[s * nc + c])))
                .collect();
            match triangulate_linear_with(&obs, options) {
                Ok(p) => {
                    assert_eq!(status[s], Ok(()), "spot {s}");
                    let q = Vector3::from(points[s]);
                    assert!(
                        (q - p).norm() < 1e-9 * (1.0 + p.norm()),
                        "spot {s}: {q} vs {p}"
                    );
                }
                Err(e) => {
                    failed += 1;
                    let got = status[s].expect_err("a failure");
                    // Reported angles and depths agree to rounding.
                    let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * (1.0 + b.abs());
                    let same = match (got, e) {
                        (
                            TriangulationError::NearParallelRays {
                                angle_deg: a,
                                min_deg: m,
                            },
                            TriangulationError::NearParallelRays {
                                angle_deg: b,
                                min_deg: n,
                            },
                        ) => close(a, b) && m == n,
                        (
                            TriangulationError::PointBehindCamera {
                                observation: i,
                                depth_mm: a,
                            },
                            TriangulationError::PointBehindCamera {
                                observation: j,
                                depth_mm: b,
                            },
                        ) => close(a, b) && i == j,
                        _ => got == e,
                    };
                    assert!(same, "spot {s}: {got:?} vs {e:?}");
                    assert!(points[s].iter().all(|v| v.is_nan()), "spot {s}");
                }
            }
        }
        assert_eq!(summary.failed, failed);
        assert_eq!(summary.solved, spots - failed);
        assert_eq!(summary.spots, spots);
        status
    }

    #[test]
    fn the_linear_batch_gives_the_per_spot_points_and_errors() {
        let paper = TriangulationOptions {
            linear_weighting: LinearWeighting::Paper,
            ..TriangulationOptions::default()
        };
        let on_plane = TriangulationOptions {
            plane: Some(screen2()),
            ..TriangulationOptions::default()
        };
        // 2 to 4 cameras take the side-by-side path (41 spots: ten blocks and one left over);
        // 9 cameras and the plane the per-spot solver.
        for nc in [2, 3, 4, 9] {
            let cams = ring(nc);
            let mut pixels = std::vec::Vec::new();
            for s in 0..41 {
                let p = Vector3::new(3500.0, -900.0 + 45.0 * s as f64, 2500.0 + 20.0 * s as f64);
                for (c, cam) in cams.iter().enumerate() {
                    let q = cam.project(&p).unwrap();
                    let wobble = 0.1 * (((s * 7 + c * 3) % 5) as f64 - 2.0);
                    pixels.push([q.x + wobble, q.y - 0.5 * wobble]);
                }
            }
            // Two spots fail for a pixel that is not finite.
            pixels[3 * nc + 1][0] = f64::NAN;
            pixels[5 * nc] = [f64::INFINITY, 0.0];
            // A spot alone gets the bits it gets among others.
            let mut all = std::vec![[0.0; 3]; 41];
            let o = TriangulationOptions::default();
            triangulate_linear_batch(&cams, &pixels, &o, &mut all, None).unwrap();
            for (s, p) in all.iter().enumerate() {
                let mut one = [[0.0; 3]];
                let px = &pixels[s * nc..(s + 1) * nc];
                triangulate_linear_batch(&cams, px, &o, &mut one, None).unwrap();
                assert!(
                    one[0]
                        .iter()
                        .zip(p)
                        .all(|(a, b)| a.to_bits() == b.to_bits()),
                    "{s}"
                );
            }
            for options in [TriangulationOptions::default(), paper, on_plane] {
                let status = linear_batch_agrees(&cams, &options, &pixels);
                let non_finite = |s: &Result<(), _>| {
                    matches!(s, Err(TriangulationError::NonFinite { what: "pixel", .. }))
                };
                assert_eq!(status.iter().filter(|s| non_finite(s)).count(), 2);
                assert_eq!(status.iter().filter(|s| s.is_ok()).count(), 39);
            }
        }
        // Near-parallel rays: the same camera twice. Behind the cameras: pixels that put the
        // rays' meeting point behind them.
        let cam = pair()[0];
        let twice = [cam, cam];
        let px = [[600.0, 500.0], [600.2, 500.1], [10.0, 10.0], [10.1, 10.05]];
        let status = linear_batch_agrees(&twice, &TriangulationOptions::default(), &px);
        assert!(
            status
                .iter()
                .all(|s| matches!(s, Err(TriangulationError::NearParallelRays { .. }))),
            "{status:?}"
        );
        let cams = pair();
        let behind = [[1279.0, 0.0], [0.0, 1023.0], [0.0, 0.0], [1279.0, 1023.0]];
        let status = linear_batch_agrees(&cams, &TriangulationOptions::default(), &behind);
        assert!(
            status
                .iter()
                .any(|s| matches!(s, Err(TriangulationError::PointBehindCamera { .. }))),
            "{status:?}"
        );

        // Whole-input problems are errors before anything is written.
        let mut points = [[7.0; 3]; 2];
        assert_eq!(
            triangulate_linear_batch(
                &cams,
                &px[..3],
                &TriangulationOptions::default(),
                &mut points,
                None
            ),
            Err(TriangulationError::LengthMismatch {
                what: "pixels",
                got: 3,
                expected: 4
            })
        );
        assert_eq!(
            triangulate_linear_batch(
                &cams[..1],
                &px[..2],
                &TriangulationOptions::default(),
                &mut points,
                None
            ),
            Err(TriangulationError::TooFewObservations { got: 1, need: 2 })
        );
        let mut broken = cams;
        broken[1].f = f64::NAN;
        assert!(matches!(
            triangulate_linear_batch(
                &broken,
                &px,
                &TriangulationOptions::default(),
                &mut points,
                None
            ),
            Err(TriangulationError::InvalidCamera { observation: 1, .. })
        ));
        assert_eq!(points, [[7.0; 3]; 2]);
    }

    #[test]
    fn messages_say_what_to_do() {
        let e = TriangulationError::NearParallelRays {
            angle_deg: 0.01,
            min_deg: 0.5,
        };
        let s = e.to_string();
        assert!(
            s.contains("0.0100 deg") && s.contains("wider baseline"),
            "{s}"
        );
        let e = TriangulationError::TooFewObservations { got: 1, need: 2 };
        assert!(e.to_string().contains("plane constraint"));
        let e = TriangulationError::PointBehindCamera {
            observation: 1,
            depth_mm: -12.0,
        };
        assert!(e.to_string().contains("-12.0000 mm"));
    }
}
