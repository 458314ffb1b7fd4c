# Type stubs of the native module gyrocal._gyrocal (built from crates/gyrocal-py/src).
# The docstrings mirror the Rust doc comments exactly; tests/python/test_stubs.py checks it.
from typing import Any, Final, Iterable, Mapping, Optional, Tuple, Union, final

import numpy as np
import numpy.typing as npt

_Float64Array = npt.NDArray[np.float64]

__all__ = [
    "Sensor",
    "Camera",
    "calibrate_tsai",
    "rotation_from_euler",
    "triangulate",
    "attitude",
    "euler_to_matrix",
    "matrix_to_euler",
    "euler_to_quaternion",
    "quaternion_to_euler",
    "GyroCalibration",
    "calibrate_gyro",
    "_panic_for_test",
    "COVARIANCE_PARAMETERS",
    "__version__",
]
__version__: Final[str]
COVARIANCE_PARAMETERS: Final[Tuple[str, str, str, str, str, str, str, str, str, str, str]]
"""Names of the rows and columns of Camera.covariance: the rotation vector wx, wy, wz (rad,
applied on the left of Camera.rotation), tx, ty, tz (mm), f (mm), kappa1 (1/mm^2), cx, cy
(px), sx."""

@final
class Sensor:
    """Data-sheet constants of a camera and its frame grabber, in Tsai's notation.

    Sensor(ncx, nfx, dx, dy, width, height)

    - ncx: number of sensor elements along a line (x direction).
    - nfx: number of pixels along a line as sampled by the frame grabber.
    - dx, dy: centre-to-centre distance of adjacent sensor elements along x and y (mm).
    - width, height: image size (pixels).

    The effective pixel pitch along x is dx * ncx / nfx (mm). Every constant must be finite
    and positive (ValueError otherwise). Sensors are immutable, compare by value, hash and
    pickle.
    """

    def __new__(
        cls, ncx: float, nfx: float, dx: float, dy: float, width: int, height: int
    ) -> Sensor: ...
    @property
    def ncx(self) -> float:
        """Number of sensor elements along a line (x direction)."""
    @property
    def nfx(self) -> float:
        """Number of pixels along a line as sampled by the frame grabber."""
    @property
    def dx(self) -> float:
        """Centre-to-centre distance of adjacent sensor elements along x (mm)."""
    @property
    def dy(self) -> float:
        """Centre-to-centre distance of adjacent sensor elements along y (mm)."""
    @property
    def width(self) -> int:
        """Image width (pixels)."""
    @property
    def height(self) -> int:
        """Image height (pixels)."""
    @property
    def dpx(self) -> float:
        """Effective pixel pitch along x, dx * ncx / nfx (mm)."""
    @property
    def dpy(self) -> float:
        """Pixel pitch along y, dy (mm)."""
    def nominal_centre(self) -> Tuple[float, float]:
        """The geometric image centre ((width - 1) / 2, (height - 1) / 2) in pixels (origin at
        the top-left pixel's centre): the default starting value of the calibrated centre.
        """
    def to_dict(self) -> dict[str, Any]:
        """The sensor as a dict {ncx, nfx, dx, dy, width, height} (the `sensor` object of the
        camera JSON).
        """
    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Sensor:
        """The sensor from a dict as returned by `to_dict` (exactly those six keys)."""
    def __eq__(self, other: object, /) -> bool: ...
    def __hash__(self) -> int: ...
    def __reduce__(self) -> Tuple[type[Sensor], Tuple[float, float, float, float, int, int]]: ...

@final
class Camera:
    """A camera in Tsai's model (Willson's conventions).

    Camera(sensor, f, kappa1, cx, cy, sx, rotation, translation)

    A world point Pw (mm) maps to the camera frame by Pc = rotation @ Pw + translation (camera
    z along the optical axis, x right, y down), to the ideal sensor point by the pinhole
    Xu = f Xc / Zc, Yu = f Yc / Zc (mm), to the observed (distorted) sensor point through
    first-order radial distortion defined from distorted to ideal, Xu = Xd (1 + kappa1 rd^2)
    with rd^2 = Xd^2 + Yd^2, and to pixels by u = sx Xd / dpx + cx, v = Yd / dpy + cy
    (pixel origin at the top-left pixel's centre, u right, v down).

    - sensor: the `Sensor`.
    - f: effective focal length (mm, > 0).
    - kappa1: radial distortion (1/mm^2).
    - cx, cy: image centre (pixels).
    - sx: horizontal scale factor (> 0; 1 when the pixel clock matches).
    - rotation: 3x3 rotation matrix, world to camera.
    - translation: (3,) translation, world to camera (mm).

    Raises ValueError if a parameter is not finite, f or sx is not positive, or rotation is
    not a rotation matrix (R R^T = I to 1e-9, det R = +1).

    Cameras are immutable. Cameras returned by `calibrate_tsai` also carry the calibration's
    results (`rms_px`, `std`, `residuals`, `covariance`, `stats`, `variant`, `rejected`, ...);
    for cameras constructed directly those attributes are None. Cameras compare equal when
    their parameters and calibration results are equal, and pickle losslessly.
    """

    def __new__(
        cls,
        sensor: Sensor,
        f: float,
        kappa1: float,
        cx: float,
        cy: float,
        sx: float,
        rotation: npt.ArrayLike,
        translation: npt.ArrayLike,
    ) -> Camera: ...
    @property
    def sensor(self) -> Sensor:
        """The sensor constants."""
    @property
    def f(self) -> float:
        """Effective focal length (mm)."""
    @property
    def kappa1(self) -> float:
        """First-order radial distortion, distorted to ideal (1/mm^2)."""
    @property
    def cx(self) -> float:
        """Image centre, x (pixels)."""
    @property
    def cy(self) -> float:
        """Image centre, y (pixels)."""
    @property
    def sx(self) -> float:
        """Horizontal scale factor (dimensionless)."""
    @property
    def rotation(self) -> _Float64Array:
        """Rotation world to camera, a new (3, 3) float64 array."""
    @property
    def translation(self) -> _Float64Array:
        """Translation world to camera (mm), a new (3,) float64 array: Pc = R Pw + T."""
    @property
    def centre_in_world(self) -> _Float64Array:
        """The optical centre in the world frame (mm), -R^T T, a new (3,) float64 array."""
    @property
    def is_calibrated(self) -> bool:
        """Whether the camera carries calibration results."""
    @property
    def rms_px(self) -> Optional[float]:
        """RMS reprojection distance over the points used (px), or None."""
    @property
    def sigma_px(self) -> Optional[float]:
        """Estimated pixel noise per coordinate, sqrt(sse / (2 n - free)) (px), or None."""
    @property
    def std(self) -> Optional[dict[str, float]]:
        """Standard deviations by parameter name, or None: f (mm), kappa1 (1/mm^2), cx, cy (px),
        sx, tx, ty, tz (mm), rx, ry, rz (Willson's Euler angles, rad) and tz_over_f. Fixed
        parameters have 0.
        """
    @property
    def residuals(self) -> Optional[_Float64Array]:
        """Reprojection residuals of the calibration's points, projected minus observed, a new
        (N, 2) float64 array in pixels (every point given, rejected ones included; NaN for a
        point that cannot be projected), or None.
        """
    @property
    def covariance(self) -> Optional[_Float64Array]:
        """Covariance of the 11 solver parameters, a new (11, 11) float64 array, or None. Order
        (see COVARIANCE_PARAMETERS): rotation vector wx, wy, wz (rad, a small rotation applied
        on the left of `rotation`), tx, ty, tz (mm), f (mm), kappa1 (1/mm^2), cx, cy (px), sx.
        Scaled by the residual variance; rows and columns of fixed parameters are zero.
        """
    @property
    def stats(self) -> Optional[dict[str, Any]]:
        """Residual statistics over the points used, or None: dict with n, mean_px, std_px
        (divisor n - 1), max_px, sse_px2 (px^2) and rms_px.
        """
    @property
    def variant(self) -> Optional[str]:
        """The calibration variant, "coplanar" or "non-coplanar", or None."""
    @property
    def rejected(self) -> Optional[npt.NDArray[np.int64]]:
        """Indices of the points rejected as outliers by the robust stage, a new int64 array
        (empty without a robust loss), or None.
        """
    @property
    def free(self) -> Optional[Tuple[str, ...]]:
        """Names of the parameters that were estimated (tuple of str), or None."""
    @property
    def iterations(self) -> Optional[int]:
        """Levenberg-Marquardt iterations of the final refinement, or None."""
    @property
    def n_points(self) -> Optional[int]:
        """Number of points given to the calibration, or None."""
    @property
    def n_rejected(self) -> Optional[int]:
        """Number of points rejected by the robust stage, or None."""
    @property
    def initial_camera(self) -> Optional[Camera]:
        """The linear stage's camera (the refinement's starting point), uncalibrated, or None."""
    def project(self, world_points: npt.ArrayLike) -> _Float64Array:
        """Projects world points (mm) to pixels.

        world_points: (N, 3) array-like (or a single (3,) point). Returns an (N, 2) float64
        array (or (2,)) of observed, i.e. distorted, pixel coordinates. Raises ValueError,
        naming the index, for a point on or behind the camera or outside the distortion's
        valid field. Releases the GIL while projecting.
        """
    def undistort(self, pixels: npt.ArrayLike) -> _Float64Array:
        """Observed pixels to ideal (undistorted) sensor coordinates (mm).

        pixels: (N, 2) array-like (or (2,)). Returns (N, 2) float64 (or (2,)): the distortion
        removed, in mm on the sensor relative to the image centre, x right, y down
        (Xu = Xd (1 + kappa1 rd^2)).
        """
    def back_project(self, pixels: npt.ArrayLike) -> Tuple[_Float64Array, _Float64Array]:
        """Rays in the world frame through observed pixels.

        pixels: (N, 2) array-like (or (2,)). Returns (origins, directions), each (N, 3) float64
        (or (3,)): every ray starts at the optical centre (mm) and has a unit direction; the
        world point imaged at the pixel is origin + t direction for some t > 0.
        """
    def euler_angles(self) -> Tuple[float, float, float]:
        """Willson's Euler angles (rx, ry, rz) of `rotation` in radians, R = Rz(rz) Ry(ry) Rx(rx),
        with ry in [-pi/2, pi/2].
        """
    def to_opencv(self) -> dict[str, Any]:
        """The equivalent OpenCV pinhole camera.

        Returns a dict: camera_matrix ((3, 3) [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], pixels),
        dist_coeffs ((5,) [k1, k2, p1, p2, k3], Brown-Conrady, ideal to distorted normalised
        coordinates), width, height (pixels) and max_error_px, the largest pixel disagreement
        between the two models over the image. The camera matrix is exact; k1, k2, k3 are
        fitted, since no finite polynomial inverts Tsai's distortion exactly. The pose is
        unchanged: rotation/translation are OpenCV's rvec (as a matrix) and tvec.
        """
    @classmethod
    def from_opencv(
        cls,
        sensor: Sensor,
        camera_matrix: npt.ArrayLike,
        dist_coeffs: npt.ArrayLike,
        rotation: Optional[npt.ArrayLike] = None,
        translation: Optional[npt.ArrayLike] = None,
    ) -> Tuple[Camera, float]:
        """A camera from OpenCV intrinsics and a pose.

        camera_matrix: (3, 3) without skew; dist_coeffs: [k1, k2, p1, p2, k3, ...] with zero
        tangential and higher terms (4 or more entries); rotation (3, 3) and translation (3,)
        world to camera (mm), defaulting to the identity and zero. kappa1 is fitted to OpenCV's
        radial model over the image. Returns (camera, max_error_px).
        """
    def to_camera_info(self) -> dict[str, Any]:
        """The ROS sensor_msgs/CameraInfo intrinsics as a dict: width, height,
        distortion_model ("plumb_bob"), d (5 floats), k (9, row-major), r (9, identity),
        p (12, row-major) and max_error_px (the plumb_bob model's largest disagreement with
        this camera, px; see `to_opencv`).
        """
    def to_dict(self) -> dict[str, Any]:
        """The camera as a dict of built-ins (json.dumps works on it).

        Keys: model ("tsai"), sensor, f_mm, kappa1_per_mm2, cx_px, cy_px, sx,
        rotation_world_to_camera (3 rows), translation_world_to_camera_mm — the camera JSON of
        the gyrocal command line — and, for calibrated cameras only, calibration (the results:
        variant, free, covariance, sigma_px, stats, std, iterations, n_points, n_rejected,
        initial_camera, rejection, residuals, rejected). Floats are exact:
        Camera.from_dict(c.to_dict()) == c.
        """
    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Camera:
        """The camera from a dict as returned by `to_dict` (the calibration entry is optional).
        Raises ValueError naming the offending key for a missing, unknown or invalid entry.
        """
    def __eq__(self, other: object, /) -> bool: ...
    __hash__: None  # type: ignore[assignment]
    def __reduce__(self) -> Tuple[Any, Tuple[dict[str, Any]]]: ...

def calibrate_tsai(
    world_points: npt.ArrayLike,
    image_points: npt.ArrayLike,
    sensor: Sensor,
    *,
    coplanar: Optional[bool] = None,
    fix: Union[str, Iterable[str], Mapping[str, Union[float, npt.ArrayLike, None]], None] = None,
    centre: Optional[npt.ArrayLike] = None,
    robust: Optional[Tuple[str, float]] = None,
    reject_px: Optional[float] = None,
    max_iterations: int = 200,
    recentre_origin: bool = True,
) -> Camera:
    """Calibrates a camera from corresponding world points and observed pixels (Tsai's method).

    world_points: (N, 3) array-like of target points (mm, a right-handed world frame).
    image_points: (N, 2) array-like of the observed pixels (origin at the top-left pixel's
    centre, u right, v down), one per world point.
    sensor: the `Sensor`.

    Keyword-only:
    - coplanar: None chooses the variant from the points (coplanar when the target's thickness
      is below 1e-3 of its extent); True/False forces Tsai's coplanar/non-coplanar method (the
      coplanar method holds sx fixed, at 1 unless fix gives it).
    - fix: None; a list of parameter names ("rotation", "tx", "ty", "tz", "f", "kappa1", "cx",
      "cy", "sx") held at their initial values (the linear stage's estimate, kappa1 = 0, the
      centre = `centre` or the sensor's nominal centre, sx = the linear stage's); or a dict
      {name: value} holding those parameters at the given values (rotation: a 3x3 world-to-
      camera matrix; tx, ty, tz, f in mm; kappa1 in 1/mm^2; cx, cy in px, also the centre the
      linear stage assumes). A value of None in the dict holds the initial value.
    - centre: (cx, cy) starting image centre in pixels (not fixed); default the sensor's
      nominal centre.
    - robust: None or ("huber" | "cauchy", scale_px): a robust loss on each point's
      reprojection distance; afterwards points farther than reject_px (default 3 scale_px)
      are dropped and the rest refitted by least squares.
    - reject_px: rejection distance (px) after a robust fit; needs `robust`.
    - max_iterations: Levenberg-Marquardt iteration limit (default 200).
    - recentre_origin: move the linear stage's working origin when the world origin lies
      almost in the camera's horizontal plane (default True); with False such data is an
      error.

    Returns the calibrated `Camera`, carrying rms_px, std, residuals, covariance, stats,
    variant and rejected. Raises ValueError for invalid input (naming the argument) and for
    every failure of the calibration (with the core's explanation). Releases the GIL while
    calibrating.
    """

def rotation_from_euler(rx: float, ry: float, rz: float) -> _Float64Array:
    """Willson's world-to-camera rotation R = Rz(rz) Ry(ry) Rx(rx) from his Euler angles
    (radians), a new (3, 3) float64 array. Inverse of Camera.euler_angles().
    """

_ArrayLike = Union[npt.ArrayLike, float]

def triangulate(
    cameras: Iterable[Camera],
    image_points: npt.ArrayLike,
    *,
    method: str = "optimal",
    return_cov: bool = False,
    sigma_px: float = 0.1,
    plane: Optional[Tuple[npt.ArrayLike, npt.ArrayLike]] = None,
) -> Union[_Float64Array, Tuple[_Float64Array, _Float64Array]]:
    """Triangulates laser spots seen by several calibrated cameras (paper section 3.3).

    cameras: a sequence of C `Camera` (calibrated, one world frame).
    image_points: (N, C, 2) array-like of observed (distorted) pixels, spot-major:
    image_points[n, c] is spot n seen by camera c (origin at the top-left pixel's centre, u
    right, v down). Every camera must see every spot: NaN or infinity is an error.

    Keyword-only:
    - method: "optimal" (default; maximum likelihood: minimises the reprojection error in
      pixels, by Gauss-Newton from the linear solution) or "linear" (the paper's eq. 33, each
      equation scaled to unit coefficients so that its residual is a distance in mm).
    - return_cov: also return each point's covariance (method "optimal" only).
    - sigma_px: standard deviation of each pixel coordinate (px, default 0.1); the covariance
      scales with its square.
    - plane: None or (point (3,), normal (3,)) in mm, world frame: constrains the points to
      this plane (a screen); then one camera suffices and the covariance has rank 2.

    Returns a new (N, 3) float64 array of points (mm, world frame), or with return_cov a tuple
    (points, cov), cov (N, 3, 3) in mm^2 (first-order propagation of sigma_px, not rescaled by
    the residual). Raises ValueError for invalid input (naming the argument) and for a spot
    that cannot be triangulated (naming the spot index, with the core's explanation: nearly
    parallel rays, a point behind a camera, ...). Releases the GIL.
    """

def attitude(
    spots: npt.ArrayLike,
    alpha: float,
    beta: float,
    *,
    method: str = "optimal",
    sigma: Optional[float] = None,
    spot_cov: Optional[npt.ArrayLike] = None,
) -> Tuple[_Float64Array, _Float64Array]:
    """The model's attitude from the four laser spots of each frame (paper section 2).

    spots: (N, 4, 3) array-like, per frame the spots [A1, A2, B1, B2] in the world frame
    (mm; z up, x from screen 1 towards screen 2, y forward), with A2 - A1 and B2 - B1
    pointing along beams A and B (for a level model A1 and B1 are on screen 1, x < 0).
    alpha, beta: the angles of beams A and B from x_d in the body's x_d-y_d plane (radians):
    D l1 = [cos alpha, sin alpha, 0], D l2 = [cos beta, sin beta, 0].

    Keyword-only (exactly one of sigma and spot_cov is required, the covariance needs it):
    - method: "optimal" (default; maximum likelihood, every attitude) or "paper" (the
      closed form of eqs. 9, 11, 6; |yaw|, |roll| < 90 deg only).
    - sigma: standard deviation of every spot coordinate (mm, isotropic, independent).
    - spot_cov: (N, 4, 3, 3) covariance of each spot (mm^2, symmetric positive definite).

    Returns (angles, cov): angles a new (N, 3) float64 array of [yaw, pitch, roll] (radians,
    eq. 2; see euler_to_matrix), cov (N, 3, 3) their covariance (rad^2), NaN for a frame at
    gimbal lock (pitch = +-90 deg), where the Euler angles are not differentiable. Raises
    ValueError for invalid input (naming the argument), for parallel beams, and for a frame
    that fails, naming the frame index with the core's explanation. Releases the GIL.
    """

def euler_to_matrix(yaw: _ArrayLike, pitch: _ArrayLike, roll: _ArrayLike) -> _Float64Array:
    """The world-to-body matrix B = D_B_W(yaw, pitch, roll) of the paper's eq. (2), D v = B W v.

    yaw (psi), pitch (theta), roll (gamma) in radians: floats, or array-likes of one shape
    (...,). Returns a new (3, 3) float64 array, or (..., 3, 3). B^T = Rz(yaw) Rx(pitch)
    Ry(-roll): yaw about z_w (up), pitch about x_d, roll about y_d (forward; positive roll
    raises x_d towards z_w). World frame: z up, x from screen 1 towards screen 2, y forward.

    For a scipy Rotation of the body-to-world orientation (scipy is not a dependency):
    Rotation.from_matrix(euler_to_matrix(yaw, pitch, roll).T). Raises ValueError for
    non-finite angles or unequal shapes.
    """

def matrix_to_euler(m: npt.ArrayLike) -> Union[Tuple[float, float, float], _Float64Array]:
    """(yaw, pitch, roll) in radians of a world-to-body matrix in the convention of eq. (2).

    m: a (3, 3) rotation matrix (orthonormal to 1e-6, det +1), or (..., 3, 3). Returns a
    tuple of three floats for one matrix, a new (..., 3) float64 array [yaw, pitch, roll]
    otherwise. Pitch in [-pi/2, pi/2], yaw and roll in (-pi, pi]. At gimbal lock
    (|cos pitch| < 1e-12) roll is 0 and yaw carries the angle that is defined. Inverse of
    euler_to_matrix. Raises ValueError, naming the index, for a matrix that is not a rotation.
    """

def euler_to_quaternion(yaw: _ArrayLike, pitch: _ArrayLike, roll: _ArrayLike) -> _Float64Array:
    """The unit quaternion [w, x, y, z] (Hamilton, scalar first, w >= 0) of the world-to-body
    matrix B = D_B_W(yaw, pitch, roll) of eq. (2): it rotates world into body coordinates,
    D v = q (W v) q*; its conjugate is the body-to-world orientation.

    yaw, pitch, roll in radians: floats, or array-likes of one shape (...,). Returns a new
    (4,) float64 array, or (..., 4).

    scipy uses scalar-last [x, y, z, w]: the body-to-world Rotation is
    Rotation.from_quat([-x, -y, -z, w]) (the conjugate), or Rotation.from_quat([x, y, z, w])
    for B itself.
    """

def quaternion_to_euler(q: npt.ArrayLike) -> Union[Tuple[float, float, float], _Float64Array]:
    """(yaw, pitch, roll) in radians of eq. (2) from a world-to-body quaternion [w, x, y, z]
    (Hamilton, scalar first; normalised first).

    q: (4,) or (..., 4). Returns a tuple of three floats for one quaternion, a new (..., 3)
    float64 array otherwise; gimbal lock as in matrix_to_euler. Raises ValueError, naming the
    index, for a zero or non-finite quaternion.
    """

@final
class GyroCalibration:
    """The result of `calibrate_gyro`: the gyro's error model
    gyro(t) = K w(t + time_offset) + bias + G f(t + time_offset) + noise, its uncertainty and
    the fit's statistics.

    t is the gyro's clock and t + time_offset the camera's (the attitude's); w the body rate
    (rad/s, body axes); f = B [0, 0, gravity] the specific force in body axes (m/s^2). K, bias
    and G are in the gyro's raw units (per rad/s, -, per m/s^2). Terms that were not estimated
    hold their fixed values (K = identity, bias = 0, G = 0, time_offset = 0) with standard
    deviation 0. to_dict() gives the whole result as built-ins (json.dumps works on it).
    """

    @property
    def K(self) -> _Float64Array:
        """Scale factors and misalignment K, a new (3, 3) float64 array (raw units per rad/s):
        row i is gyro axis i's response to the body rate's x, y, z components.
        """
    @property
    def bias(self) -> _Float64Array:
        """Bias, a new (3,) float64 array (raw units)."""
    @property
    def G(self) -> _Float64Array:
        """g-sensitivity G, a new (3, 3) float64 array (raw units per m/s^2 of the specific force
        in body axes).
        """
    @property
    def time_offset(self) -> float:
        """Offset added to the gyro's timestamps to put them on the camera clock (s)."""
    @property
    def std(self) -> dict[str, Union[_Float64Array, float]]:
        """Standard deviations, a dict with the keys and shapes of the estimate: K (3, 3), bias
        (3,), G (3, 3) as new float64 arrays and time_offset (float); 0 for the terms not
        estimated.
        """
    @property
    def covariance(self) -> _Float64Array:
        """Covariance of the 22 parameters, a new (22, 22) float64 array in the order of
        parameter_names: K row-major (K11, K12, ..., K33), bias (b1, b2, b3), G row-major
        (G11, ..., G33), time_offset (dt). Rows and columns of the terms not estimated are zero.
        """
    @property
    def parameter_names(self) -> Tuple[str, ...]:
        """Names of the rows and columns of covariance (tuple of 22 str): "K11" ... "K33", "b1",
        "b2", "b3", "G11" ... "G33", "dt".
        """
    @property
    def terms(self) -> Tuple[str, ...]:
        """Names of the terms that were estimated (tuple of str, among "K", "bias", "G",
        "time_offset").
        """
    @property
    def residual_rms(self) -> float:
        """RMS of the residual rotation per axis over the intervals used (rad): the measured
        relative rotation between consecutive attitudes against the corrected gyro's.
        """
    @property
    def allan(self) -> Tuple[_Float64Array, _Float64Array]:
        """The overlapping Allan deviation of the corrected gyro's error, (taus, adev): taus a new
        (n,) float64 array of averaging times (s, octaves of the attitude interval), adev a new
        (n, 3) float64 array, one column per body axis (rad/s). From the residual rotations of
        consecutive attitude intervals (the longest run without a gap) summed into an angle per
        axis; it holds the attitude's white noise (slope -1) as well as the gyro's noise (angle
        random walk: slope -1/2).
        """
    @property
    def rate_noise_psd(self) -> float:
        """Power spectral density of the gyro's rate noise used in the fit (rad^2/s, the angle
        random walk squared), estimated from the residuals (the whitened chi-square equals its
        degrees of freedom). It is only loosely determined, to a factor of about 2, when the
        attitude's noise dominates each interval; the standard deviations scale with its square
        root.
        """
    @property
    def chi2(self) -> float:
        """Whitened chi-square of the residuals at the solution."""
    @property
    def dof(self) -> int:
        """Degrees of freedom: 3 per interval less the estimated parameters."""
    @property
    def intervals(self) -> int:
        """Number of attitude intervals used."""
    @property
    def intervals_skipped(self) -> int:
        """Number of attitude intervals left out: gaps in the attitude (over 0.1 s) or in the gyro
        (over 0.05 s), or not covered by gyro samples.
        """
    @property
    def attitude_variance(self) -> Optional[float]:
        """The isotropic attitude error variance per axis (rad^2) estimated from the residuals when
        euler_cov was None; None when euler_cov was given, or when it could not be estimated
        (then the nominal (1e-5 rad)^2 was used).
        """
    def to_dict(self) -> dict[str, Any]:
        """The result as a dict of built-ins (lists, floats, ints, str, None; json.dumps works on
        it). Keys: K, bias, G, time_offset, std (K, bias, G, time_offset), covariance (22
        rows), parameter_names, terms, residual_rms, rate_noise_psd, chi2, dof, intervals,
        intervals_skipped, attitude_variance, allan (taus, adev: n rows of 3).
        """

def calibrate_gyro(
    t_att: npt.ArrayLike,
    euler: npt.ArrayLike,
    t_gyro: npt.ArrayLike,
    gyro: npt.ArrayLike,
    *,
    euler_cov: Optional[npt.ArrayLike] = None,
    gravity: float = 9.80665,
    terms: Union[str, Iterable[str], None] = None,
) -> GyroCalibration:
    """Calibrates a gyro against the optical attitude: estimates K, bias, G and time_offset of
    gyro(t) = K w(t + time_offset) + bias + G f(t + time_offset) + noise (see GyroCalibration).

    t_att: (M,) attitude times (s, camera clock), strictly increasing.
    euler: (M, 3) attitudes [yaw, pitch, roll] (radians, eq. 2; see euler_to_matrix).
    t_gyro: (N,) gyro times (s, gyro clock), strictly increasing.
    gyro: (N, 3) raw gyro output, any unit (K converts rad/s to it: with rad/s, K is near the
    identity).

    Keyword-only:
    - euler_cov: (M, 3, 3) covariance of each row of euler (rad^2; as returned by attitude),
      or None: the attitude's noise is then unknown, and is taken as isotropic and the same
      for every sample: a first fit with a nominal (1e-5 rad)^2 per axis, the variance
      estimated from the correlation of consecutive residuals (see attitude_variance), and the
      final fit with it.
    - gravity: magnitude of gravity (m/s^2, default 9.80665); f = B [0, 0, gravity].
    - terms: None (all four) or a list of the terms to estimate among "K", "bias", "G",
      "time_offset"; the others hold K = identity, bias = 0, G = 0, time_offset = 0.

    The clock offset is searched within +-0.5 s first. Attitude intervals longer than 0.1 s and
    gyro gaps longer than 0.05 s are left out. Returns a GyroCalibration. Raises ValueError for
    invalid input (naming the argument: wrong shapes, NaN, times that do not increase, unknown
    term names) and for a failed calibration (with the core's explanation: the streams do not
    overlap, a term is not excited by the motion, ...). Releases the GIL.
    """

def _panic_for_test(detached: bool = False) -> None: ...
