//! Tsai's camera model (paper section 3.1, eqs. 12-17), in Willson's conventions.
//!
//! A world point `Pw` (mm) maps to the camera frame by `Pc = R Pw + T` (eq. 12; camera z along
//! the optical axis, x right, y down), to the ideal (undistorted) sensor point by the pinhole
//! `Xu = f Xc / Zc`, `Yu = f Yc / Zc` (eq. 13), to the observed (distorted) sensor point by
//! first-order radial distortion defined from distorted to ideal,
//! `Xu = Xd (1 + kappa1 rd^2)` with `rd^2 = Xd^2 + Yd^2` (eqs. 14-15), and to pixels by
//! `u = sx Xd / dpx + Cx`, `v = Yd / dpy + Cy` with `dpx = dx Ncx / Nfx`, `dpy = dy` (eq. 16).
//!
//! Projecting a world point therefore inverts the distortion: `rd` is a root of the cubic
//! `kappa1 rd^3 + rd - ru = 0`, solved in closed form here. Undistorting an observed pixel is
//! explicit.

use crate::math::{abs, acos, cbrt, cos, sq, sqrt};
use crate::rotation::{nearest_rotation, tsai_euler_from_rotation};
use nalgebra::{Matrix2, Matrix3, Vector2, Vector3};
use serde::{Deserialize, Serialize};

/// Data-sheet constants of a camera and its frame grabber, in Tsai's notation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sensor {
    /// Number of sensor elements along a line (x direction).
    pub ncx: f64,
    /// Number of pixels along a line as sampled by the frame grabber.
    pub nfx: f64,
    /// Centre-to-centre distance of adjacent sensor elements along x (mm).
    pub dx: f64,
    /// Centre-to-centre distance of adjacent sensor elements along y (mm).
    pub dy: f64,
    /// Image width (pixels).
    pub width: u32,
    /// Image height (pixels).
    pub height: u32,
}

impl Sensor {
    /// Effective pixel pitch along x, `d'x = dx Ncx / Nfx` (mm, eq. 16).
    #[inline]
    pub fn dpx(&self) -> f64 {
        self.dx * self.ncx / self.nfx
    }
    /// Pixel pitch along y (mm).
    #[inline]
    pub fn dpy(&self) -> f64 {
        self.dy
    }
    /// The geometric centre of the image in pixels, `((width - 1) / 2, (height - 1) / 2)`.
    /// This is only a starting value for the calibrated image centre.
    pub fn nominal_centre(&self) -> (f64, f64) {
        (
            (f64::from(self.width) - 1.0) * 0.5,
            (f64::from(self.height) - 1.0) * 0.5,
        )
    }
    /// Checks that every constant is finite and positive.
    pub fn validate(&self) -> Result<(), CameraError> {
        let fields = [
            ("ncx", self.ncx),
            ("nfx", self.nfx),
            ("dx", self.dx),
            ("dy", self.dy),
            ("width", f64::from(self.width)),
            ("height", f64::from(self.height)),
        ];
        for (name, value) in fields {
            if !value.is_finite() || value <= 0.0 {
                return Err(CameraError::InvalidSensor { field: name, value });
            }
        }
        // Each constant can be fine while the effective pitch dx ncx / nfx over- or
        // underflows, which would make every projection inf or NaN.
        let dpx = self.dpx();
        if !dpx.is_finite() || dpx <= 0.0 {
            return Err(CameraError::InvalidSensor {
                field: "dpx = dx * ncx / nfx",
                value: dpx,
            });
        }
        Ok(())
    }
}

/// Errors of the camera model.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error, serde::Serialize)]
pub enum CameraError {
    /// The point is on or behind the camera's image plane (`Zc <= 0`).
    #[error(
        "point is behind the camera (depth {depth_mm} mm along the optical axis); check the \
         world frame's handedness and the camera's pose"
    )]
    BehindCamera {
        /// Depth `Zc` of the point in the camera frame (mm).
        depth_mm: f64,
    },
    /// With barrel distortion (`kappa1 < 0`) the model folds back beyond an ideal radius; the
    /// point lies outside the region where the distortion is invertible.
    #[error(
        "ideal image radius {radius_mm} mm exceeds the largest radius {limit_mm} mm that \
         kappa1 = {kappa1} can produce: the point is outside the lens model's valid field"
    )]
    OutsideDistortionRange {
        /// Ideal radius of the point on the sensor (mm).
        radius_mm: f64,
        /// Largest ideal radius the model reaches (mm).
        limit_mm: f64,
        /// The distortion coefficient (1/mm^2).
        kappa1: f64,
    },
    /// A sensor constant is missing, zero, negative or not finite.
    #[error("sensor constant `{field}` is {value}; it must be finite and positive")]
    InvalidSensor {
        /// Name of the field.
        field: &'static str,
        /// Its value.
        value: f64,
    },
    /// A camera parameter is not finite, or the rotation is not a rotation.
    #[error("camera parameter `{field}` is invalid: {reason}")]
    InvalidParameter {
        /// Name of the parameter.
        field: &'static str,
        /// What is wrong.
        reason: &'static str,
    },
}

/// A calibrated camera in Tsai's model.
///
/// Serialises (serde) to the JSON documented in `docs/camera-json.md`; `f64` values survive a
/// JSON round trip exactly.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "CameraRecord", into = "CameraRecord")]
pub struct Camera {
    /// The data-sheet constants.
    pub sensor: Sensor,
    /// Effective focal length (mm).
    pub f: f64,
    /// First-order radial distortion, distorted to ideal (1/mm^2).
    pub kappa1: f64,
    /// Image centre, x (pixels).
    pub cx: f64,
    /// Image centre, y (pixels).
    pub cy: f64,
    /// Horizontal scale factor (dimensionless; 1 for a camera whose pixel clock matches).
    pub sx: f64,
    /// Rotation world to camera.
    pub rotation: Matrix3<f64>,
    /// Translation world to camera (mm): `Pc = rotation Pw + translation`.
    pub translation: Vector3<f64>,
}

/// A ray in the world frame: `origin + t direction`, `t >= 0`, `direction` a unit vector.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ray {
    /// The camera's optical centre in the world frame (mm).
    pub origin: Vector3<f64>,
    /// Unit direction in the world frame.
    pub direction: Vector3<f64>,
}

/// Ideal radius below which the distortion is inverted by Newton's method from `rd = ru`
/// rather than by the closed form, whose cancellation would lose digits when
/// `|kappa1| ru^2` is tiny.
const SMALL_DISTORTION: f64 = 1e-4;

/// Below this `|kappa1| ru^2` (every lens of the rigs and of Willson's data: the fold of a
/// barrel lens is at 4/27) the distorted radius starts from the series of the root to
/// seven terms, relative error below `7752 e^7` = 6.1e-6, which the two Newton steps bring to
/// the last bit; the closed form costs a cube root or an `acos` and a `cos`, several times
/// more.
const SERIES_DISTORTION: f64 = 0.05;

/// Solves `kappa1 rd^3 + rd = ru` for the distorted radius `rd >= 0` that continues the
/// undistorted branch (`rd -> ru` as `kappa1 -> 0`).
///
/// A series for small and moderate distortion, else the closed form (Cardano for one real
/// root, the trigonometric form for three); then Newton steps bring the result to the last
/// bit.
pub fn distorted_radius(ru: f64, kappa1: f64) -> Result<f64, CameraError> {
    if ru == 0.0 || kappa1 == 0.0 {
        return Ok(ru);
    }
    let e = kappa1 * ru * ru;
    let mut rd = if abs(e) < SMALL_DISTORTION {
        // rd = ru (1 - e + 3 e^2 - 12 e^3 + ...): the series is already accurate to ~1e-16 here.
        ru * (1.0 - e + 3.0 * e * e - 12.0 * e * e * e)
    } else if abs(e) < SERIES_DISTORTION {
        // rd / ru = sum_n (-e)^n C(3n, n) / (2n + 1), by Lagrange inversion.
        let s = 1.0 + e * (-1.0 + e * (3.0 + e * (-12.0 + e * (55.0 + e * (-273.0 + e * 1428.0)))));
        ru * s
    } else if kappa1 > 0.0 {
        // rd^3 + p rd - q = 0, p = 1/kappa1 > 0: one real root.
        let p = 1.0 / kappa1;
        let q = ru / kappa1;
        let disc = sqrt(sq(q * 0.5) + sq(p / 3.0) * (p / 3.0));
        // Written to avoid cancellation: cbrt(q/2 + disc) - cbrt(disc - q/2).
        let a = cbrt(q * 0.5 + disc);
        a - p / (3.0 * a)
    } else {
        // kappa1 < 0: rd + kappa1 rd^3 rises to its maximum at rd_max = 1/sqrt(-3 kappa1).
        let rd_max = 1.0 / sqrt(-3.0 * kappa1);
        let ru_max = 2.0 / 3.0 * rd_max;
        if ru > ru_max {
            return Err(CameraError::OutsideDistortionRange {
                radius_mm: ru,
                limit_mm: ru_max,
                kappa1,
            });
        }
        // Three real roots of rd^3 - rd/|k| + ru/|k| = 0; the branch through the origin is
        // the one with angle offset 4 pi / 3 in the trigonometric solution.
        let m = 2.0 * rd_max;
        let arg = (-ru / ru_max).clamp(-1.0, 1.0);
        let phi = acos(arg) / 3.0;
        m * cos(phi + 4.0 * core::f64::consts::PI / 3.0)
    };
    // Newton polish on g(rd) = rd (1 + kappa1 rd^2) - ru.
    for _ in 0..2 {
        let g = rd * (1.0 + kappa1 * rd * rd) - ru;
        let dg = 1.0 + 3.0 * kappa1 * rd * rd;
        if dg <= 0.0 {
            break;
        }
        rd -= g / dg;
    }
    Ok(rd)
}

/// Derivatives of one projected pixel with respect to the camera frame point, the focal
/// length, the distortion and the pixel-conversion parameters.
#[derive(Debug, Clone, Copy)]
pub struct ProjectionJacobian {
    /// Projected pixel.
    pub pixel: Vector2<f64>,
    /// Camera-frame point.
    pub camera_point: Vector3<f64>,
    /// d pixel / d Pc (2x3).
    pub d_camera_point: nalgebra::Matrix2x3<f64>,
    /// d pixel / d f.
    pub d_f: Vector2<f64>,
    /// d pixel / d kappa1.
    pub d_kappa1: Vector2<f64>,
    /// d pixel / d sx.
    pub d_sx: Vector2<f64>,
}

impl Camera {
    /// The world point in the camera frame, `Pc = R Pw + T` (eq. 12).
    #[inline]
    pub fn world_to_camera(&self, world: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * world + self.translation
    }

    /// The optical centre in the world frame, `-R^T T`.
    pub fn centre_in_world(&self) -> Vector3<f64> {
        -(self.rotation.transpose() * self.translation)
    }

    /// Ideal (undistorted) sensor point (mm) to distorted sensor point (mm).
    pub fn distort(&self, ideal: &Vector2<f64>) -> Result<Vector2<f64>, CameraError> {
        let ru = ideal.norm();
        if ru == 0.0 {
            return Ok(*ideal);
        }
        let rd = distorted_radius(ru, self.kappa1)?;
        Ok(ideal * (rd / ru))
    }

    /// Distorted sensor point (mm) to ideal sensor point (mm): `Xu = Xd (1 + kappa1 rd^2)`.
    #[inline]
    pub fn undistort(&self, distorted: &Vector2<f64>) -> Vector2<f64> {
        distorted * (1.0 + self.kappa1 * distorted.norm_squared())
    }

    /// Distorted sensor point (mm) to pixel (eq. 16 inverted).
    #[inline]
    pub fn sensor_to_pixel(&self, d: &Vector2<f64>) -> Vector2<f64> {
        Vector2::new(
            self.sx * d.x / self.sensor.dpx() + self.cx,
            d.y / self.sensor.dpy() + self.cy,
        )
    }

    /// Pixel to distorted sensor point (mm), eq. (16).
    #[inline]
    pub fn pixel_to_sensor(&self, p: &Vector2<f64>) -> Vector2<f64> {
        Vector2::new(
            self.sensor.dpx() * (p.x - self.cx) / self.sx,
            self.sensor.dpy() * (p.y - self.cy),
        )
    }

    /// Observed pixel to the ideal (undistorted) sensor point in mm.
    #[inline]
    pub fn undistort_pixel(&self, p: &Vector2<f64>) -> Vector2<f64> {
        self.undistort(&self.pixel_to_sensor(p))
    }

    /// Projects a world point (mm) to a pixel.
    pub fn project(&self, world: &Vector3<f64>) -> Result<Vector2<f64>, CameraError> {
        self.project_camera_point(&self.world_to_camera(world))
    }

    /// Projects a camera-frame point (mm) to a pixel.
    pub fn project_camera_point(&self, pc: &Vector3<f64>) -> Result<Vector2<f64>, CameraError> {
        if !(pc.z > 0.0) {
            return Err(CameraError::BehindCamera { depth_mm: pc.z });
        }
        let ideal = Vector2::new(self.f * pc.x / pc.z, self.f * pc.y / pc.z);
        let d = self.distort(&ideal)?;
        Ok(self.sensor_to_pixel(&d))
    }

    /// Projects a camera-frame point and returns the analytic derivatives the calibration and
    /// triangulation solvers need.
    pub fn project_with_jacobian(
        &self,
        pc: &Vector3<f64>,
    ) -> Result<ProjectionJacobian, CameraError> {
        if !(pc.z > 0.0) {
            return Err(CameraError::BehindCamera { depth_mm: pc.z });
        }
        let iz = 1.0 / pc.z;
        let (xn, yn) = (pc.x * iz, pc.y * iz);
        let ideal = Vector2::new(self.f * xn, self.f * yn);
        let d = self.distort(&ideal)?;
        let r2 = d.norm_squared();
        // d solves g(d) = d (1 + k r^2) - ideal = 0. dg/dd = a I + 2 k d d^T with a = 1 + k r^2;
        // its inverse is (I - b d d^T / (a + b r^2)) / a with b = 2k.
        let a = 1.0 + self.kappa1 * r2;
        let b = 2.0 * self.kappa1;
        let denom = a + b * r2;
        if !(a > 0.0 && denom > 0.0) {
            return Err(CameraError::OutsideDistortionRange {
                radius_mm: ideal.norm(),
                limit_mm: f64::NAN,
                kappa1: self.kappa1,
            });
        }
        let ddt = d * d.transpose();
        let ainv: Matrix2<f64> = (Matrix2::identity() - ddt * (b / denom)) / a;
        let s = Matrix2::new(
            self.sx / self.sensor.dpx(),
            0.0,
            0.0,
            1.0 / self.sensor.dpy(),
        );
        let sa = s * ainv;
        let dideal_dpc = nalgebra::Matrix2x3::new(
            self.f * iz,
            0.0,
            -self.f * xn * iz,
            0.0,
            self.f * iz,
            -self.f * yn * iz,
        );
        Ok(ProjectionJacobian {
            pixel: self.sensor_to_pixel(&d),
            camera_point: *pc,
            d_camera_point: sa * dideal_dpc,
            d_f: sa * Vector2::new(xn, yn),
            d_kappa1: sa * (-d * r2),
            d_sx: Vector2::new(d.x / self.sensor.dpx(), 0.0),
        })
    }

    /// The ray in the world frame on which every point imaged at pixel `p` lies.
    pub fn back_project(&self, p: &Vector2<f64>) -> Ray {
        let u = self.undistort_pixel(p);
        let dir_c = Vector3::new(u.x, u.y, self.f).normalize();
        let rt = self.rotation.transpose();
        Ray {
            origin: self.centre_in_world(),
            direction: rt * dir_c,
        }
    }

    /// Willson's Euler angles `(Rx, Ry, Rz)` of the rotation (radians), `R = Rz Ry Rx`.
    pub fn euler_angles(&self) -> (f64, f64, f64) {
        tsai_euler_from_rotation(&self.rotation)
    }

    /// Checks that every parameter is finite, `f > 0`, `sx > 0`, and that `rotation` is a
    /// rotation matrix to 1e-9.
    pub fn validate(&self) -> Result<(), CameraError> {
        self.sensor.validate()?;
        let scalars = [
            ("f", self.f),
            ("kappa1", self.kappa1),
            ("cx", self.cx),
            ("cy", self.cy),
            ("sx", self.sx),
        ];
        for (field, v) in scalars {
            if !v.is_finite() {
                return Err(CameraError::InvalidParameter {
                    field,
                    reason: "not finite",
                });
            }
        }
        if self.f <= 0.0 {
            return Err(CameraError::InvalidParameter {
                field: "f",
                reason: "must be positive",
            });
        }
        if self.sx <= 0.0 {
            return Err(CameraError::InvalidParameter {
                field: "sx",
                reason: "must be positive",
            });
        }
        if !self.translation.iter().all(|v| v.is_finite()) {
            return Err(CameraError::InvalidParameter {
                field: "translation",
                reason: "not finite",
            });
        }
        if !self.rotation.iter().all(|v| v.is_finite()) {
            return Err(CameraError::InvalidParameter {
                field: "rotation",
                reason: "not finite",
            });
        }
        let ortho = (self.rotation * self.rotation.transpose() - Matrix3::identity()).amax();
        if ortho > 1e-9 || self.rotation.determinant() < 0.0 {
            return Err(CameraError::InvalidParameter {
                field: "rotation",
                reason: "not a rotation matrix (R R^T != I or det R < 0)",
            });
        }
        Ok(())
    }

    /// An OpenCV-style pinhole camera with the Brown-Conrady radial coefficients fitted to this
    /// camera's distortion over the image (see [`OpenCvCamera`]).
    pub fn to_opencv(&self) -> OpenCvCamera {
        let fx = self.f * self.sx / self.sensor.dpx();
        let fy = self.f / self.sensor.dpy();
        // Tsai maps distorted to ideal, OpenCV ideal to distorted, both radial: in normalised
        // coordinates (x = X / f), xu = xd (1 + k rd^2) with k = kappa1 f^2, and OpenCV wants
        // xd = xu (1 + k1 ru^2 + k2 ru^4 + k3 ru^6). The series inverse is
        // k1 = -k, k2 = 3 k^2, k3 = -12 k^3; a least-squares fit over the image's radii
        // (weighting each radius by the ring of pixels at it) does better, so we fit.
        let k = self.kappa1 * self.f * self.f;
        let max_rd = self.max_distorted_radius_mm() / self.f;
        let mut ata = Matrix3::<f64>::zeros();
        let mut atb = Vector3::<f64>::zeros();
        let samples = 400;
        for i in 1..=samples {
            let rd = max_rd * f64::from(i) / f64::from(samples);
            let ru = rd * (1.0 + k * rd * rd);
            if ru <= 0.0 {
                continue;
            }
            // Residual rd/ru - 1 = k1 ru^2 + k2 ru^4 + k3 ru^6, weighted by ru (ring area).
            let w = sqrt(rd);
            let r2 = ru * ru;
            let row = Vector3::new(r2, r2 * r2, r2 * r2 * r2) * w;
            ata += row * row.transpose();
            atb += row * ((rd / ru - 1.0) * w);
        }
        let coeffs = ata
            .cholesky()
            .map(|c| c.solve(&atb))
            .unwrap_or_else(|| Vector3::new(-k, 3.0 * k * k, -12.0 * k * k * k));
        let mut cam = OpenCvCamera {
            camera_matrix: [[fx, 0.0, self.cx], [0.0, fy, self.cy], [0.0, 0.0, 1.0]],
            dist_coeffs: [coeffs.x, coeffs.y, 0.0, 0.0, coeffs.z],
            width: self.sensor.width,
            height: self.sensor.height,
            max_error_px: 0.0,
        };
        cam.max_error_px = self.opencv_max_error_px(&cam);
        cam
    }

    /// Largest distorted radius (mm) of any pixel of the image, measured from the image centre.
    fn max_distorted_radius_mm(&self) -> f64 {
        let (w, h) = (
            f64::from(self.sensor.width) - 1.0,
            f64::from(self.sensor.height) - 1.0,
        );
        let mut m: f64 = 0.0;
        for (u, v) in [(0.0, 0.0), (w, 0.0), (0.0, h), (w, h)] {
            m = m.max(self.pixel_to_sensor(&Vector2::new(u, v)).norm());
        }
        m
    }

    /// Largest pixel distance between this camera and the OpenCV model over a grid covering
    /// the image (every 8th pixel and the borders).
    fn opencv_max_error_px(&self, cv: &OpenCvCamera) -> f64 {
        let (w, h) = (self.sensor.width, self.sensor.height);
        let mut worst: f64 = 0.0;
        let step = 8;
        let mut v = 0;
        while v < h {
            let mut u = 0;
            while u < w {
                let p = Vector2::new(f64::from(u), f64::from(v));
                let ideal = self.undistort_pixel(&p);
                let q = cv.project_normalised(&Vector2::new(ideal.x / self.f, ideal.y / self.f));
                worst = worst.max((q - p).norm());
                u = if u + step >= w && u != w - 1 {
                    w - 1
                } else {
                    u + step
                };
            }
            v = if v + step >= h && v != h - 1 {
                h - 1
            } else {
                v + step
            };
        }
        worst
    }

    /// The ROS `sensor_msgs/CameraInfo` of this camera (distortion model `plumb_bob`, from
    /// [`Camera::to_opencv`], so it carries that conversion's approximation).
    pub fn to_camera_info(&self) -> CameraInfo {
        let cv = self.to_opencv();
        let k = cv.camera_matrix;
        CameraInfo {
            width: self.sensor.width,
            height: self.sensor.height,
            distortion_model: "plumb_bob",
            d: cv.dist_coeffs,
            k: [k[0][0], 0.0, k[0][2], 0.0, k[1][1], k[1][2], 0.0, 0.0, 1.0],
            r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p: [
                k[0][0], 0.0, k[0][2], 0.0, 0.0, k[1][1], k[1][2], 0.0, 0.0, 0.0, 1.0, 0.0,
            ],
            max_error_px: cv.max_error_px,
        }
    }

    /// A Tsai camera from an OpenCV camera (`camera_matrix`, `dist_coeffs` of length 4, 5 or
    /// more: only `k1, k2, k3` are used, tangential terms must be zero) and the pose
    /// `rotation`, `translation` (world to camera, the same convention as OpenCV's
    /// `rvec`/`tvec`). `kappa1` is fitted to OpenCV's radial model over the image; the fit's
    /// worst pixel error is returned beside the camera.
    pub fn from_opencv(
        sensor: Sensor,
        camera_matrix: &[[f64; 3]; 3],
        dist_coeffs: &[f64],
        rotation: Matrix3<f64>,
        translation: Vector3<f64>,
    ) -> Result<(Camera, f64), CameraError> {
        sensor.validate()?;
        let k = camera_matrix;
        if !k.iter().flatten().all(|v| v.is_finite()) || !dist_coeffs.iter().all(|v| v.is_finite())
        {
            return Err(CameraError::InvalidParameter {
                field: "camera_matrix",
                reason: "camera_matrix and dist_coeffs must be finite",
            });
        }
        if k[1][0] != 0.0 || k[2] != [0.0, 0.0, 1.0] {
            return Err(CameraError::InvalidParameter {
                field: "camera_matrix",
                reason: "must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]",
            });
        }
        if !(k[0][0] > 0.0 && k[1][1] > 0.0) {
            return Err(CameraError::InvalidParameter {
                field: "camera_matrix",
                reason: "the focal lengths fx and fy must be positive",
            });
        }
        if abs(k[0][1]) > 1e-12 * abs(k[0][0]) {
            return Err(CameraError::InvalidParameter {
                field: "camera_matrix",
                reason: "skew is not zero; Tsai's model has no skew",
            });
        }
        let coeff = |i: usize| dist_coeffs.get(i).copied().unwrap_or(0.0);
        if coeff(2) != 0.0 || coeff(3) != 0.0 {
            return Err(CameraError::InvalidParameter {
                field: "dist_coeffs",
                reason: "tangential terms p1, p2 are not zero; Tsai's model is radial only",
            });
        }
        if dist_coeffs.iter().skip(5).any(|v| *v != 0.0) {
            return Err(CameraError::InvalidParameter {
                field: "dist_coeffs",
                reason: "rational or thin-prism terms beyond k3 are not zero",
            });
        }
        let (fx, fy) = (k[0][0], k[1][1]);
        let f = fy * sensor.dpy();
        let sx = fx * sensor.dpx() / f;
        let mut cam = Camera {
            sensor,
            f,
            kappa1: 0.0,
            cx: k[0][2],
            cy: k[1][2],
            sx,
            rotation: nearest_rotation(&rotation),
            translation,
        };
        cam.validate()?;
        let cv = OpenCvCamera {
            camera_matrix: *k,
            dist_coeffs: [coeff(0), coeff(1), 0.0, 0.0, coeff(4)],
            width: sensor.width,
            height: sensor.height,
            max_error_px: 0.0,
        };
        // Fit kappa (normalised) in xu = xd (1 + kappa rd^2) to OpenCV's forward model: for
        // each ideal radius ru, OpenCV gives rd; least squares on ru / rd - 1 = kappa rd^2.
        let max_rd = cam.max_distorted_radius_mm() / f;
        let (mut num, mut den) = (0.0, 0.0);
        for i in 1..=400 {
            let ru = max_rd * f64::from(i) / 400.0;
            let rd = ru * cv.radial_factor(ru * ru);
            if rd <= 0.0 {
                continue;
            }
            let w = rd; // ring area
            num += w * rd * rd * (ru / rd - 1.0);
            den += w * sq(rd * rd);
        }
        let kappa = if den > 0.0 { num / den } else { 0.0 };
        cam.kappa1 = kappa / (f * f);
        // Extreme coefficients or focal lengths can overflow the fit.
        cam.validate()?;
        let err = cam.opencv_max_error_px(&cv);
        if !err.is_finite() {
            return Err(CameraError::InvalidParameter {
                field: "dist_coeffs",
                reason: "the distortion cannot be represented by Tsai's kappa1 over the image",
            });
        }
        Ok((cam, err))
    }
}

/// An OpenCV-style camera: `camera_matrix` `[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]` and
/// `dist_coeffs` `[k1, k2, p1, p2, k3]` (Brown-Conrady, mapping ideal to distorted normalised
/// coordinates).
///
/// The conversion from Tsai's model is exact in the camera matrix and approximate in the
/// distortion: Tsai's one coefficient maps distorted to ideal points, OpenCV's polynomial maps
/// ideal to distorted, and no finite polynomial inverts the other exactly. `k1, k2, k3` are
/// fitted over the image's radii; `max_error_px` is the largest pixel disagreement between the
/// two models anywhere on the image (typically well below 0.01 px for moderate distortion).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OpenCvCamera {
    /// Intrinsic matrix.
    pub camera_matrix: [[f64; 3]; 3],
    /// `[k1, k2, p1, p2, k3]`.
    pub dist_coeffs: [f64; 5],
    /// Image width (pixels).
    pub width: u32,
    /// Image height (pixels).
    pub height: u32,
    /// Largest disagreement with the Tsai model over the image (pixels).
    pub max_error_px: f64,
}

impl OpenCvCamera {
    /// `1 + k1 r^2 + k2 r^4 + k3 r^6`.
    fn radial_factor(&self, r2: f64) -> f64 {
        let [k1, k2, _, _, k3] = self.dist_coeffs;
        1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    }

    /// Pixel of an ideal normalised point `(X/Z, Y/Z)` under OpenCV's model.
    pub fn project_normalised(&self, xn: &Vector2<f64>) -> Vector2<f64> {
        let s = self.radial_factor(xn.norm_squared());
        let k = &self.camera_matrix;
        Vector2::new(k[0][0] * xn.x * s + k[0][2], k[1][1] * xn.y * s + k[1][2])
    }
}

/// The fields of a ROS `sensor_msgs/msg/CameraInfo` that describe the intrinsics.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CameraInfo {
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// Always `plumb_bob`.
    pub distortion_model: &'static str,
    /// `[k1, k2, t1, t2, k3]`.
    pub d: [f64; 5],
    /// Row-major 3x3 intrinsic matrix.
    pub k: [f64; 9],
    /// Rectification (identity: a single camera).
    pub r: [f64; 9],
    /// Row-major 3x4 projection matrix.
    pub p: [f64; 12],
    /// Largest disagreement of the plumb_bob model with the Tsai camera (pixels).
    pub max_error_px: f64,
}

/// The JSON shape of a [`Camera`]; names carry their units.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct CameraRecord {
    model: CameraModelTag,
    sensor: Sensor,
    f_mm: f64,
    kappa1_per_mm2: f64,
    cx_px: f64,
    cy_px: f64,
    sx: f64,
    /// Row-major rotation, world to camera.
    rotation_world_to_camera: [[f64; 3]; 3],
    translation_world_to_camera_mm: [f64; 3],
}

#[derive(Serialize, Deserialize)]
enum CameraModelTag {
    #[serde(rename = "tsai")]
    Tsai,
}

impl From<Camera> for CameraRecord {
    fn from(c: Camera) -> Self {
        let r = c.rotation;
        CameraRecord {
            model: CameraModelTag::Tsai,
            sensor: c.sensor,
            f_mm: c.f,
            kappa1_per_mm2: c.kappa1,
            cx_px: c.cx,
            cy_px: c.cy,
            sx: c.sx,
            rotation_world_to_camera: [
                [r[(0, 0)], r[(0, 1)], r[(0, 2)]],
                [r[(1, 0)], r[(1, 1)], r[(1, 2)]],
                [r[(2, 0)], r[(2, 1)], r[(2, 2)]],
            ],
            translation_world_to_camera_mm: [c.translation.x, c.translation.y, c.translation.z],
        }
    }
}

impl TryFrom<CameraRecord> for Camera {
    type Error = CameraError;
    fn try_from(r: CameraRecord) -> Result<Self, CameraError> {
        let m = r.rotation_world_to_camera;
        let cam = Camera {
            sensor: r.sensor,
            f: r.f_mm,
            kappa1: r.kappa1_per_mm2,
            cx: r.cx_px,
            cy: r.cy_px,
            sx: r.sx,
            rotation: Matrix3::new(
                m[0][0], m[0][1], m[0][2], m[1][0], m[1][1], m[1][2], m[2][0], m[2][1], m[2][2],
            ),
            translation: Vector3::from(r.translation_world_to_camera_mm),
        };
        cam.validate()?;
        Ok(cam)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rotation::rotation_from_tsai_euler;
    use std::string::ToString;

    pub(crate) fn star_i() -> Sensor {
        Sensor {
            ncx: 576.0,
            nfx: 576.0,
            dx: 0.023,
            dy: 0.023,
            width: 576,
            height: 384,
        }
    }

    fn willson_truth() -> Camera {
        let d = core::f64::consts::PI / 180.0;
        Camera {
            sensor: star_i(),
            f: 70.0,
            kappa1: -6e-4,
            cx: 262.0,
            cy: 212.0,
            sx: 1.0,
            rotation: rotation_from_tsai_euler(30.0 * d, 1.0 * d, 2.0 * d),
            translation: Vector3::new(-100.0, -85.0, 2000.0),
        }
    }

    #[test]
    fn distortion_inverse_is_exact() {
        for kappa1 in [-6e-4, -1e-2, -1e-9, 0.0, 1e-9, 6e-4, 5e-2] {
            // 0.99 / 1.01 (kappa1 = 5e-2) and 2.2 / 2.3 (kappa1 = -1e-2) put |kappa1| ru^2 just
            // below / above the series' limit, 0.05.
            for ru in [0.0, 1e-6, 0.5, 0.99, 1.01, 2.2, 2.3, 3.0, 6.0, 8.0] {
                match distorted_radius(ru, kappa1) {
                    Ok(rd) => {
                        let back = rd * (1.0 + kappa1 * rd * rd);
                        assert!(
                            (back - ru).abs() <= 4e-16 * ru.max(1.0),
                            "k={kappa1} ru={ru}"
                        );
                        // On the undistorted branch: the derivative stays positive.
                        assert!(1.0 + 3.0 * kappa1 * rd * rd > 0.0);
                    }
                    Err(CameraError::OutsideDistortionRange { limit_mm, .. }) => {
                        assert!(kappa1 < 0.0 && ru > limit_mm);
                    }
                    Err(e) => panic!("{e}"),
                }
            }
        }
    }

    #[test]
    fn project_then_back_project_hits_the_point() {
        let cam = willson_truth();
        let pw = Vector3::new(150.0, 90.0, 40.0);
        let px = cam.project(&pw).unwrap();
        let ray = cam.back_project(&px);
        let v = pw - ray.origin;
        let off_axis = (v - ray.direction * v.dot(&ray.direction)).norm();
        assert!(off_axis < 1e-9, "{off_axis}");
        // undistort(distort(x)) = x
        let ideal = Vector2::new(2.1, -1.7);
        let back = cam.undistort(&cam.distort(&ideal).unwrap());
        assert!((back - ideal).norm() < 1e-14);
    }

    #[test]
    fn reproduces_willson_residual_statistics() {
        // ncc_cpcc.dat's parameters must give the printed distorted image plane error.
        let text = include_str!("../../../tests/data/willson-tsai/ncc_cd.dat");
        let cam = Camera {
            sensor: star_i(),
            f: 6.9974574039e+01,
            kappa1: -6.0670974902e-04,
            cx: 2.6241093943e+02,
            cy: 2.1245332863e+02,
            sx: 1.0001750178e+00,
            rotation: rotation_from_tsai_euler(
                5.2348854202e-01,
                1.7487199438e-02,
                3.5000242904e-02,
            ),
            translation: Vector3::new(-1.0026888844e+02, -8.5323234810e+01, 1.9997618730e+03),
        };
        let (mut sse, mut n, mut max) = (0.0, 0, 0.0f64);
        for line in text.lines() {
            let v: [f64; 5] = {
                let mut it = line.split_whitespace().map(|s| s.parse::<f64>().unwrap());
                core::array::from_fn(|_| it.next().unwrap())
            };
            let p = cam.project(&Vector3::new(v[0], v[1], v[2])).unwrap();
            let e = (p - Vector2::new(v[3], v[4])).norm();
            sse += e * e;
            max = max.max(e);
            n += 1;
        }
        assert_eq!(n, 300);
        assert!((sse - 2.401149).abs() < 2e-6, "sse {sse}");
        assert!((max - 0.251662).abs() < 2e-6, "max {max}");
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let cam = willson_truth();
        let pc = cam.world_to_camera(&Vector3::new(180.0, 10.0, 20.0));
        let j = cam.project_with_jacobian(&pc).unwrap();
        let h = 1e-6;
        for k in 0..3 {
            let mut dp = Vector3::zeros();
            dp[k] = h;
            let fd = (cam.project_camera_point(&(pc + dp)).unwrap()
                - cam.project_camera_point(&(pc - dp)).unwrap())
                / (2.0 * h);
            assert!((fd - j.d_camera_point.column(k)).norm() < 1e-6);
        }
        let bump = |f: &dyn Fn(&mut Camera, f64), h: f64| {
            let (mut a, mut b) = (cam, cam);
            f(&mut a, h);
            f(&mut b, -h);
            (a.project_camera_point(&pc).unwrap() - b.project_camera_point(&pc).unwrap())
                / (2.0 * h)
        };
        assert!((bump(&|c, h| c.f += h, 1e-5) - j.d_f).norm() < 1e-6);
        assert!((bump(&|c, h| c.kappa1 += h, 1e-9) - j.d_kappa1).norm() < 1e-3 * j.d_kappa1.norm());
        assert!((bump(&|c, h| c.sx += h, 1e-7) - j.d_sx).norm() < 1e-5);
    }

    #[test]
    fn json_round_trip_is_lossless() {
        let mut cam = willson_truth();
        cam.f = 69.974_574_039_123_45;
        cam.kappa1 = -6.067_097_490_2e-4 * (1.0 + 1e-15);
        let json = serde_json::to_string(&cam).unwrap();
        let back: Camera = serde_json::from_str(&json).unwrap();
        assert_eq!(cam, back);
        // A corrupted rotation is refused with a message naming the field.
        let mut v: serde_json::Value = serde_json::from_str(&json).unwrap();
        v["rotation_world_to_camera"][0][0] = serde_json::json!(2.0);
        let err = serde_json::from_value::<Camera>(v).unwrap_err().to_string();
        assert!(err.contains("rotation"), "{err}");
        let unknown = json.replacen("{", "{\"focal\":1.0,", 1);
        assert!(
            serde_json::from_str::<Camera>(&unknown)
                .unwrap_err()
                .to_string()
                .contains("focal")
        );
    }

    #[test]
    fn opencv_conversion_is_close_and_round_trips() {
        let cam = willson_truth();
        let cv = cam.to_opencv();
        assert!(cv.max_error_px < 0.01, "max error {} px", cv.max_error_px);
        assert!((cv.camera_matrix[0][0] - 70.0 / 0.023).abs() < 1e-9);
        let (back, err) = Camera::from_opencv(
            cam.sensor,
            &cv.camera_matrix,
            &cv.dist_coeffs,
            cam.rotation,
            cam.translation,
        )
        .unwrap();
        assert!(err < 0.01);
        assert!((back.f - cam.f).abs() < 1e-12 && (back.sx - cam.sx).abs() < 1e-12);
        assert!(
            (back.kappa1 - cam.kappa1).abs() < 1e-3 * cam.kappa1.abs(),
            "{} vs {}",
            back.kappa1,
            cam.kappa1
        );
        let info = cam.to_camera_info();
        assert_eq!(info.k[0], cv.camera_matrix[0][0]);
        assert_eq!(info.p[10], 1.0);
    }
}
