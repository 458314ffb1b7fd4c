# Type stubs of the native module gyrocal._gyrocal (built from crates/gyrocal-py/src).
# The docstrings mirror the Rust doc comments exactly; tests/python/test_stubs.py checks it.
import os
from typing import (
    Any,
    Callable,
    Final,
    Iterable,
    Iterator,
    Mapping,
    Optional,
    SupportsIndex,
    Tuple,
    Union,
    final,
    overload,
)

import numpy as np
import numpy.typing as npt

_Float64Array = npt.NDArray[np.float64]
_PathLike = Union[str, "os.PathLike[str]"]
# None or False: silent; True: a tqdm bar; a callable: called as progress(done, total).
_Progress = Union[bool, Callable[[int, int], object], None]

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
    "RunResult",
    "run",
    "euler_to_scipy_quat",
    "euler_to_scipy",
    "scipy_to_euler",
    "Attitude",
    "RecordingArrays",
    "read_recording",
    "simulate",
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
        """The linear stage's camera (the refinement's starting point), uncalibrated, or None (also
        for a camera read from a camera file, which does not store it).
        """
    def project(self, world_points: npt.ArrayLike) -> _Float64Array:
        """Projects world points (mm) to pixels.

        world_points: (N, 3) array-like (or a single (3,) point). Returns an (N, 2) float64
        array (or (2,)) of observed, i.e. distorted, pixel coordinates. Raises ValueError,
        naming the index, for a point on or behind the camera, outside the distortion's valid
        field, or whose pixel overflows (not finite). Releases the GIL while projecting.
        """
    def undistort(self, pixels: npt.ArrayLike) -> _Float64Array:
        """Observed pixels to ideal (undistorted) sensor coordinates (mm).

        pixels: (N, 2) array-like (or (2,)). Returns (N, 2) float64 (or (2,)): the distortion
        removed, in mm on the sensor relative to the image centre, x right, y down
        (Xu = Xd (1 + kappa1 rd^2)). Raises ValueError, naming the index, for a result that
        overflows (not finite).
        """
    def back_project(self, pixels: npt.ArrayLike) -> Tuple[_Float64Array, _Float64Array]:
        """Rays in the world frame through observed pixels.

        pixels: (N, 2) array-like (or (2,)). Returns (origins, directions), each (N, 3) float64
        (or (3,)): every ray starts at the optical centre (mm) and has a unit direction; the
        world point imaged at the pixel is origin + t direction for some t > 0. Raises
        ValueError, naming the index, for a ray that overflows (not finite).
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
        *,
        tolerance_px: float = 0.1,
        strict: bool = False,
    ) -> Tuple[Camera, float]:
        """A camera from OpenCV intrinsics and a pose.

        camera_matrix: (3, 3) [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0;
        dist_coeffs: [k1, k2, p1, p2, k3, ...] with zero tangential and higher terms (4 or more
        entries; shape (n,), or OpenCV's (1, n) or (n, 1)); rotation, world to camera: a (3, 3)
        matrix or OpenCV's rvec (a Rodrigues vector, (3,), (3, 1) or (1, 3), converted), and
        translation (mm, (3,), (3, 1) or (1, 3)), defaulting to the identity and zero. kappa1
        is fitted to OpenCV's radial model over the image; a single kappa1 cannot follow a
        strong polynomial distortion (k1 = -0.12 leaves tenths of a pixel to pixels, with the
        field of view).

        Keyword-only:
        - tolerance_px: the largest disagreement of the two models over the image accepted
          silently (px, default 0.1).
        - strict: above the tolerance, raise ValueError (True) instead of warning (False, the
          default: a UserWarning naming the error and the tolerance).

        Returns (camera, max_error_px); raises ValueError for invalid intrinsics or a distortion
        that Tsai's kappa1 cannot represent.
        """
    def to_camera_info(self) -> dict[str, Any]:
        """The ROS sensor_msgs/CameraInfo intrinsics as a dict: width, height,
        distortion_model ("plumb_bob"), d (5 floats), k (9, row-major), r (9, identity),
        p (12, row-major) and max_error_px (the plumb_bob model's largest disagreement with
        this camera, px; see `to_opencv`).
        """
    @classmethod
    def load(cls, path: _PathLike) -> Camera:
        """Reads a camera file (JSON: what gyrocal calibrate and simulate write,
        docs/camera-json.md; a bare camera object is read too).

        path: str or os.PathLike. The calibration record, when the file has one, gives the
        calibration's results (rms_px, std, covariance, residuals, ...; initial_camera is None:
        files do not store it, nor the survey record of calibrate-cameras). Raises
        FileNotFoundError for a missing file and ValueError naming the file and the field for a
        malformed one.
        """
    def save(self, path: _PathLike, *, overwrite: bool = False) -> None:
        """Writes the camera file that Camera.load and the gyrocal command line read (JSON,
        docs/camera-json.md), with the calibration record when the camera is calibrated.

        path: str or os.PathLike. overwrite (keyword-only, default False): replace an existing
        file; without it an existing file raises FileExistsError and is left untouched. The
        file is written to a temporary file and renamed into place: it is never half written.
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
    (radians), a new (3, 3) float64 array. Inverse of Camera.euler_angles(). Raises
    ValueError for an angle that is not finite.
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
    alpha, beta: the angles of beams A and B from x_d in the body's x_d-y_d plane (radians,
    within +-pi/2: a larger one is taken for degrees and refused): D l1 = [cos alpha,
    sin alpha, 0], D l2 = [cos beta, sin beta, 0].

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
    (...,), a float going with arrays (euler_to_matrix(yaw, 0.0, 0.0)). Returns a new (3, 3)
    float64 array, or (..., 3, 3). B^T = Rz(yaw) Rx(pitch)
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

    yaw, pitch, roll in radians: floats, or array-likes of one shape (...,), a float going
    with arrays. Returns a new (4,) float64 array, or (..., 4).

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
    and G are in the gyro's raw units (per rad/s, -, per m/s^2). The further terms, when
    estimated, add asymmetry |w| + nonlinearity_quadratic w^2 + nonlinearity_cubic w^3 (per
    axis) and G2 @ [fx^2, fy^2, fx fy, fx fz, fy fz]. Terms that were not estimated hold their
    fixed values (K = identity, bias = 0, G = 0, time_offset = 0, the further terms 0) with
    standard deviation 0. to_dict() gives the whole result as built-ins (json.dumps works on it),
    GyroCalibration.from_dict() restores it exactly; results compare equal when every number
    is equal, and pickle losslessly.

    A result of run (or GyroCalibration.load of a gyro.json written by `gyrocal run` or
    `gyrocal calibrate-gyro`) also carries the optical reference's uncertainty budget:
    std_reference, std_total, budget (each source's share), budget_sources and exact_sources
    (docs/uncertainty.md); they are None (or empty) for calibrate_gyro's results.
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
    def asymmetry(self) -> _Float64Array:
        """Scale-factor asymmetry A, a new (3,) float64 array (raw units per rad/s): output i gains
        A[i] |w_i|, its slope K_ii + A_i for positive rates and K_ii - A_i for negative ones;
        zero unless the term "asymmetry" was estimated.
        """
    @property
    def nonlinearity_quadratic(self) -> _Float64Array:
        """Quadratic scale-factor nonlinearity, a new (3,) float64 array (raw units per
        (rad/s)^2): output i gains N2[i] w_i^2; zero unless "nonlinearity" was estimated.
        """
    @property
    def nonlinearity_cubic(self) -> _Float64Array:
        """Cubic scale-factor nonlinearity, a new (3,) float64 array (raw units per (rad/s)^3):
        output i gains N3[i] w_i^3; zero unless "nonlinearity" was estimated.
        """
    @property
    def G2(self) -> _Float64Array:
        """g-squared sensitivity, a new (3, 5) float64 array (raw units per (m/s^2)^2): the
        output gains G2 @ [fx^2, fy^2, fx fy, fx fz, fy fz]. In a 1-g field fz^2 is not
        separable: the squares' coefficients are less fz^2's, whose g^2 times is in the bias.
        Zero unless "G2" was estimated.
        """
    @property
    def separation(self) -> Optional[_Float64Array]:
        """Each parameter's separation, a new (len(parameter_names),) float64 array: the share of
        its information the other estimated parameters leave it (1: the motion separates it
        from them; below 0.01: poorly separated, its std over ten times what it would be
        alone); 0 for the terms not estimated. None for a result rebuilt from a dict or
        gyro.json without it.
        """
    @property
    def autocorrelation(self) -> Optional[_Float64Array]:
        """Each parameter's standard-deviation factor for the attitude errors' correlation from
        frame to frame, a new (len(parameter_names),) float64 array, at least 1 (1 for the terms
        not estimated): the covariance includes it. None for a result rebuilt from a dict or
        gyro.json without it.
        """
    @property
    def poorly_separated(self) -> Tuple[Tuple[str, float, Optional[str], float], ...]:
        """The estimated parameters the motion separates poorly (separation below 0.01), a tuple
        of (name, separation, most correlated parameter, correlation).
        """
    @property
    def motion_range(self) -> Optional[dict[str, _Float64Array]]:
        """The rates and specific forces the motion covered, per body axis, the range over which
        the calibration holds: a dict with rate (3 rows of [lowest, highest], rad/s) and force
        (m/s^2), or None for a result rebuilt from a dict without it.
        """
    @property
    def std(self) -> dict[str, Union[_Float64Array, float]]:
        """Standard deviations, a dict with the keys and shapes of the estimate: K (3, 3), bias
        (3,), G (3, 3), asymmetry, nonlinearity_quadratic, nonlinearity_cubic (3,) and G2
        (3, 5) as new float64 arrays and time_offset (float); 0 for the terms not estimated.
        """
    @property
    def covariance(self) -> _Float64Array:
        """Covariance of the 52 parameters, a new (52, 52) float64 array in the order of
        parameter_names: K row-major (K11, K12, ..., K33), bias (b1, b2, b3), G row-major
        (G11, ..., G33), time_offset (dt), the bias drift's rate (br1, br2, br3; raw units per
        s) and quadratic coefficient (bq1, bq2, bq3; raw units per s^2), the asymmetry (A1, A2,
        A3), the quadratic and cubic nonlinearity (N2_1 ... N2_3, N3_1 ... N3_3) and G2
        row-major (D1xx, D1yy, D1xy, D1xz, D1yz, D2xx, ..., D3yz). Rows and columns of the
        terms not estimated are zero.
        """
    @property
    def parameter_names(self) -> Tuple[str, ...]:
        """Names of the rows and columns of covariance (tuple of 52 str): "K11" ... "K33", "b1",
        "b2", "b3", "G11" ... "G33", "dt", "br1", "br2", "br3", "bq1", "bq2", "bq3", "A1", "A2",
        "A3", "N2_1", "N2_2", "N2_3", "N3_1", "N3_2", "N3_3", "D1xx" ... "D3yz".
        """
    @property
    def terms(self) -> Tuple[str, ...]:
        """Names of the terms that were estimated (tuple of str, among "K", "bias", "G",
        "time_offset", "bias_rate", "bias_quadratic", "asymmetry", "nonlinearity", "G2").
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
    def rate_noise(self) -> str:
        """Where rate_noise_psd came from: "estimated"; "upper_bound" when the gyro's noise is
        below what the attitude resolves over the recording (the PSD at which the chi-square
        lies two standard deviations low; the uncertainties are then conservative);
        or "given" (the rate_noise_psd argument).
        """
    @property
    def linearity(self) -> Optional[dict[str, Any]]:
        """The fit's check of its linear regime, on which its standard deviations rest: a dict with
        least_determined and time_offset (the chi-square's rises at minus and plus one standard
        deviation along the least determined combination of the parameters and along the clock
        offset, None when it is not estimated; each is 1 when the residuals are linear in the
        parameters over that range), least_determined_by (the two parameters weighing most in
        that combination, as in parameter_names; None in a dict written before it was kept),
        holds (every rise within a ratio of 1.25 of 1) and failure (None when it holds, else the
        direction that fails, its rises and what they mean: a rise that is not positive or not
        finite says the fit is not at a minimum there, or the model is not defined one standard
        deviation away). When it does not hold (records of a second or two) the standard
        deviations do not describe the errors, and calibrate_gyro warns (RuntimeWarning) with
        failure. None for a result rebuilt from a dict written before the check existed.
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
    @property
    def std_reference(self) -> Optional[dict[str, Union[_Float64Array, float]]]:
        """The optical reference's standard deviations (all its sources together: camera
        calibration, marker survey, beam angles, spot frames; docs/uncertainty.md), a dict
        like std; None without a budget (calibrate_gyro's results).
        """
    @property
    def std_total(self) -> Optional[dict[str, Union[_Float64Array, float]]]:
        """The total standard deviations, statistical and reference together (the two are
        independent), a dict like std; None without a budget. Never below std.
        """
    @property
    def budget(self) -> Optional[dict[str, dict[str, Union[_Float64Array, float]]]]:
        """Each reference source's share: a dict from the source's name (those of
        budget_sources) to a dict like std of the standard deviations that source alone gives;
        None without a budget. The statistical share is std.
        """
    @property
    def budget_sources(self) -> Tuple[str, ...]:
        """The reference's sources the budget has a covariance for (tuple of str, among "camera
        calibration", "marker survey", "beam angles", "spot frames"); empty without a budget.
        """
    @property
    def exact_sources(self) -> Tuple[str, ...]:
        """The sources taken as exact, each with why (tuple of str, e.g. "marker survey (the rig
        file gives no marker uncertainty)"); empty without a budget.
        """
    @classmethod
    def load(cls, path: _PathLike) -> GyroCalibration:
        """The gyro result of a gyro report (gyro.json) written by `gyrocal run` or `gyrocal
        calibrate-gyro -o`, with its budget: equal to what run returns for the same recording.
        Raises FileNotFoundError for a missing file and ValueError, naming the file and what
        is wrong, for a file that is not such a report (or one written by a gyrocal too old to
        hold the fit).
        """
    def to_dict(self) -> dict[str, Any]:
        """The result as a dict of built-ins (lists, floats, ints, str, None; json.dumps works on
        it). Keys: K, bias, G, time_offset, std (K, bias, G, time_offset), covariance (one row
        per parameter name), parameter_names, terms, residual_rms, rate_noise_psd, rate_noise, linearity, chi2, dof,
        intervals, intervals_skipped, attitude_variance, allan (taus, adev: n rows of 3),
        coarse_time_offset (s, the clock-offset search's result, or None), iterations, the
        bias drift bias_rate (raw units/s), bias_quadratic (raw units/s^2) with its epoch
        bias_epoch (s, gyro clock), the further terms asymmetry, nonlinearity_quadratic,
        nonlinearity_cubic and G2, separation and autocorrelation (one per parameter, or None) and motion_range
        (rate and force, or None); the budget: std_reference and std_total (like std, or
        None) and budget_std (None, or every parameter's standard deviation by source in
        parameter_names order: parameter_names, sources (name, std), std_reference, std_total,
        exact, frames, frames_held; gyro.json's budget_std). Floats are exact:
        GyroCalibration.from_dict(c.to_dict()) == c.
        """
    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> GyroCalibration:
        """The result from a dict as returned by to_dict (std and parameter_names are derived and
        only checked for presence). Raises ValueError naming the offending key for a missing,
        unknown or invalid entry.
        """
    def to_dataframe(self) -> Any:
        """The coefficients as a pandas DataFrame (pandas is imported here; it is not a
        dependency: ImportError without it), one row per parameter, indexed by
        parameter_names: value, std, with a budget std_reference, std_total and one column
        per source ("std camera calibration", ...), unit (raw/(rad/s) for K, raw for the bias,
        raw/(m/s^2) for G, s for dt, raw/s and raw/s^2 for the drift, raw/(rad/s),
        raw/(rad/s)^2 and raw/(rad/s)^3 for the asymmetry and nonlinearity, raw/(m/s^2)^2 for
        G2; raw is the gyro's output unit) and estimated (whether its term was fitted).
        """
    def __eq__(self, other: object, /) -> bool: ...
    def __reduce__(self) -> Tuple[Any, Tuple[dict[str, Any]]]: ...

@final
class RunResult:
    """The result of run: the attitude of every posed frame, the gyro's calibration with the
    reference's uncertainty budget, the cameras measured with, the pipeline's counts and the
    files written.

    - attitude: Attitude (euler, cov and t, s from the first posed frame: the gyro fit's
      epoch).
    - gyro: GyroCalibration, with std_reference, std_total, budget, budget_sources and
      exact_sources.
    - cameras: dict from camera id to Camera (self-calibrated, or each calibrated on its own
      with self_calibration=False), the rig's order.
    - summary: dict of the pipeline's counts (frames, posed, incomplete, decode_errors,
      unassociated, pose_errors, calibration_images, stray_frames, stray_blobs).
    - self_calibrated: whether the rig was self-calibrated.
    - files: dict from role ("cameras", a list; "adjustment", None without self-calibration;
      "attitude_mcap", "attitude_csv", "gyro") to the paths written, or None when run had no
      output_dir.
    """

    @property
    def attitude(self) -> Attitude:
        """The attitude of every posed frame (Attitude: euler, cov, t in s from the first posed
        frame).
        """
    @property
    def gyro(self) -> GyroCalibration:
        """The gyro's calibration with the reference's uncertainty budget (GyroCalibration)."""
    @property
    def cameras(self) -> dict[str, Camera]:
        """The cameras measured with: a dict from camera id to Camera, the rig's order."""
    @property
    def summary(self) -> dict[str, int]:
        """The pipeline's counts (dict): frames, posed, incomplete, decode_errors, unassociated,
        pose_errors, calibration_images, stray_frames, stray_blobs.
        """
    @property
    def self_calibrated(self) -> bool:
        """Whether the rig was self-calibrated."""
    @property
    def files(self) -> Optional[dict[str, Any]]:
        """The files written (dict: cameras, adjustment, attitude_mcap, attitude_csv, gyro), or
        None when run had no output_dir.
        """

def run(
    rig: _PathLike,
    recording: _PathLike,
    output_dir: Optional[_PathLike] = None,
    *,
    self_calibration: bool = True,
    terms: Union[str, Iterable[str], None] = None,
    rate_noise_psd: Optional[float] = None,
    time_offset: float = 0.0,
    max_time_offset: Optional[float] = None,
    gyro_range: Optional[float] = None,
    force: bool = False,
    progress: _Progress = None,
) -> RunResult:
    """Runs the whole chain on a recording, as `gyrocal run` does (docs/uncertainty.md): the
    cameras calibrated from its marker sequence and, by default, the rig self-calibrated from
    the marker sequence and the spot frames together; the attitude of every frame; the gyro
    fitted against it; and the optical reference's errors carried into the gyro's parameters
    (GyroCalibration's std_reference, std_total and budget).

    rig: the rig file (TOML, docs/rig.md; str or os.PathLike), with the markers' survey and
    beam-angle uncertainties the budget uses.
    recording: the recording (MCAP) with the marker sequence, the spot images and the gyro.
    output_dir: None (the results are made in a temporary directory, removed before run
    returns) or a directory (created if missing) that receives the files `gyrocal run` writes
    except its plots: <camera id>.json, rig-adjustment.json (with self-calibration),
    attitude.mcap, attitude.csv and gyro.json (which GyroCalibration.load reads back).

    Keyword-only:
    - self_calibration: True (default) self-calibrates the rig; False calibrates each camera
      from its own markers only.
    - terms, rate_noise_psd, time_offset, max_time_offset: the gyro fit's, as calibrate_gyro
      takes them.
    - gyro_range: None or the magnitude (raw units) at which a gyro component is saturated.
    - force: replace existing files in output_dir (default False: FileExistsError, before any
      work for gyro.json, and nothing is replaced).
    - progress: None, a callable called as progress(done, 100) with the percent of the run
      done, on the calling thread, or True for a tqdm bar.

    Returns a RunResult. Raises FileNotFoundError for a missing rig or recording,
    FileExistsError for an existing output without force=True, and ValueError naming the step
    and the file for the rest (a rig file that does not parse, a recording without a marker
    sequence or gyro topic, a calibration or fit that fails). Warns (RuntimeWarning) when the
    gyro fit is outside its linear regime, as calibrate_gyro does. Runs on a worker thread
    without the GIL; Ctrl-C raises KeyboardInterrupt within a frame, leaving every output
    either as it was or complete.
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
    rate_noise_psd: Optional[float] = None,
    time_offset: float = 0.0,
    max_time_offset: Optional[float] = None,
    progress: _Progress = None,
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
    - terms: None (the static model: "K", "bias", "G", "time_offset") or a list of the terms
      to estimate among those and "bias_rate", "bias_quadratic" (the bias drifting over the
      recording, b(t) = bias + bias_rate (t - bias_epoch) + bias_quadratic (t - bias_epoch)^2,
      the epoch mid-recording on the gyro clock), "asymmetry" (+ A |w| per axis),
      "nonlinearity" (+ N2 w^2 + N3 w^3 per axis) and "G2" (+ G2 @ [fx^2, fy^2, fx fy, fx fz,
      fy fz]), IEEE Std 952's and 1431's further terms (docs/gyro.md says which a free swing
      resolves); the others hold K = identity, bias = 0, G = 0, time_offset = 0, no drift and
      no further term.
    - rate_noise_psd: None (estimated from the residuals) or the gyro's rate-noise power
      spectral density (rad^2/s, the angle random walk squared, e.g. from a datasheet); the
      result's rate_noise is then "given".
    - time_offset: the clock offset's initial value (s, added to t_gyro to put it on the
      camera's clock; default 0): the centre of a bounded search, or the value when
      "time_offset" is not among the terms.
    - max_time_offset: None (search every clock offset at which the two streams overlap by a
      quarter of the shorter) or a bound (s) on the search around time_offset; bound it when a
      periodic or very short motion makes the offset ambiguous (the error says so).
    - progress: None, a callable called as progress(done, total) with the passes done of 3
      (the fit; the attitude noise's estimate and the second fit; the Allan deviation), on the
      calling thread, or True for a tqdm bar (tqdm is optional: without it, a UserWarning and
      no bar).

    The gyro's output may be in any unit (counts, volts, deg/s), its axes in any order and sign:
    the fit starts from K, the bias and the clock offset found from the data (docs/gyro.md).
    Attitude intervals longer than 0.1 s and gyro gaps longer than 0.05 s are left out. Returns
    a GyroCalibration. Raises ValueError for invalid input (naming the argument: wrong shapes,
    NaN, times that do not increase, unknown term names) and for a failed calibration (with the
    core's explanation: the streams do not overlap, the output does not follow the motion, the
    clock offset is ambiguous, a term is not excited by the motion, ...), and names the likely
    unit for times
    that look like ms, us or ns (their median spacing longer than the longest interval the fit
    uses) or angles that look like degrees (a pitch beyond pi/2 in every row, or beyond pi).
    Runs on a worker thread without the GIL; Ctrl-C raises KeyboardInterrupt within about
    50 ms (the fit stops at its next iteration). Warns
    (RuntimeWarning) when the fit is outside its linear regime (see GyroCalibration.linearity):
    its standard deviations then do not describe its errors.
    """

def euler_to_scipy_quat(yaw: _ArrayLike, pitch: _ArrayLike, roll: _ArrayLike) -> _Float64Array:
    """The body-to-world quaternion in scipy's order, [x, y, z, w] (scalar last), of the attitude
    (yaw, pitch, roll) of eq. (2): what scipy.spatial.transform.Rotation.from_quat takes for the
    model's orientation in the world (Rotation.apply maps body coordinates to world ones). It
    is the conjugate of euler_to_quaternion's [w, x, y, z] (which represents the world-to-body
    matrix B), reordered: [-x, -y, -z, w], w >= 0. Needs no scipy.

    yaw, pitch, roll in radians: floats, or array-likes of one shape (...,), a float going
    with arrays. Returns a new (4,) float64 array, or (..., 4). Raises ValueError for
    non-finite angles or unequal shapes.
    """

def euler_to_scipy(yaw: _ArrayLike, pitch: _ArrayLike, roll: _ArrayLike) -> Any:
    """The attitude (yaw, pitch, roll) of eq. (2) as a scipy.spatial.transform.Rotation of the
    model's orientation in the world, body to world: rotation.as_matrix() is B^T (the
    transpose of euler_to_matrix) and rotation.apply(v_body) gives world coordinates.
    scipy is imported when called (it is not a dependency of gyrocal).

    yaw, pitch, roll in radians: floats, or 1-D array-likes of one length N (a Rotation of N
    rotations). Equal to Rotation.from_quat(euler_to_scipy_quat(yaw, pitch, roll)). Raises
    ImportError without scipy, ValueError for non-finite angles or unequal shapes.
    """

def scipy_to_euler(rotation: Any) -> Union[Tuple[float, float, float], _Float64Array]:
    """(yaw, pitch, roll) in radians of eq. (2) from a scipy.spatial.transform.Rotation of the
    model's orientation, body to world (as euler_to_scipy returns it): the inverse of
    euler_to_scipy.

    rotation: a scipy Rotation (one, or N). Returns a tuple of three floats for one rotation, a
    new (N, 3) float64 array [yaw, pitch, roll] otherwise; pitch in [-pi/2, pi/2], gimbal lock
    as in matrix_to_euler. Raises ValueError for an object without as_matrix().
    """

@final
class Attitude:
    """A series of N attitudes of the model: [yaw, pitch, roll] in radians (the paper's eq. (2);
    see euler_to_matrix), optionally with their covariance and times.

    Attitude(euler, cov=None, t=None)

    - euler: (N, 3) array-like [yaw, pitch, roll] (rad), or one (3,) attitude; finite.
    - cov: None or (N, 3, 3) covariance of each row (rad^2; NaN allowed, as attitude returns
      at gimbal lock; infinity is refused).
    - t: None or (N,) times (s; finite).

    Build it from attitude's result, Attitude(*gyrocal.attitude(spots, ...)), or from
    read_recording's, Attitude.from_recording(rec). matrix gives the world-to-body matrices B,
    quaternion their [w, x, y, z]; to_scipy() the scipy Rotation of the body-to-world
    orientation, scipy_quat() its [x, y, z, w] quaternion. Attitudes are immutable, compare
    equal when every number is equal (NaN equal to NaN), and pickle losslessly. Raises
    ValueError for wrong shapes or non-finite angles or times, naming the argument, and for
    angles that look like degrees (a pitch beyond pi/2 in every row, or beyond pi).
    """

    def __new__(
        cls,
        euler: npt.ArrayLike,
        cov: Optional[npt.ArrayLike] = None,
        t: Optional[npt.ArrayLike] = None,
    ) -> Attitude: ...
    @classmethod
    def from_recording(cls, rec: Mapping[str, Any]) -> Attitude:
        """The attitudes of a read_recording result: Attitude(rec["euler"], rec["euler_cov"],
        rec["t"]).
        """
    @property
    def euler(self) -> _Float64Array:
        """[yaw, pitch, roll] (rad), a new (N, 3) float64 array."""
    @property
    def cov(self) -> Optional[_Float64Array]:
        """Covariance of each row of euler (rad^2), a new (N, 3, 3) float64 array, or None."""
    @property
    def t(self) -> Optional[_Float64Array]:
        """Times (s), a new (N,) float64 array, or None."""
    @property
    def matrix(self) -> _Float64Array:
        """The world-to-body matrices B of eq. (2) (D v = B W v), a new (N, 3, 3) float64 array."""
    @property
    def quaternion(self) -> _Float64Array:
        """The quaternions [w, x, y, z] (Hamilton, scalar first, w >= 0) of B, as
        euler_to_quaternion gives them, a new (N, 4) float64 array.
        """
    def scipy_quat(self) -> _Float64Array:
        """The body-to-world quaternions in scipy's order [x, y, z, w] (scalar last), a new (N, 4)
        float64 array (see euler_to_scipy_quat); needs no scipy.
        """
    def to_scipy(self) -> Any:
        """A scipy.spatial.transform.Rotation of the N body-to-world orientations (as_matrix() is
        B^T; apply maps body coordinates to world ones). Imports scipy (not a dependency):
        raises ImportError without it.
        """
    @classmethod
    def from_scipy(
        cls, rotation: Any, cov: Optional[npt.ArrayLike] = None, t: Optional[npt.ArrayLike] = None
    ) -> Attitude:
        """The attitudes of a scipy Rotation of body-to-world orientations (the inverse of
        to_scipy), with optional cov (N, 3, 3) and t (N,).
        """
    def to_dict(self) -> dict[str, Any]:
        """The attitudes as a dict of built-ins (json.dumps works on it when cov has no NaN):
        euler (N rows of 3), cov (N 3x3 lists, or None), t (list, or None). Floats are exact:
        Attitude.from_dict(a.to_dict()) == a.
        """
    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Attitude:
        """The attitudes from a dict as returned by to_dict. Raises ValueError naming the
        offending key for a missing, unknown or invalid entry.
        """
    def to_dataframe(self) -> Any:
        """The attitudes as a pandas DataFrame (pandas is imported here; it is not a dependency:
        ImportError without it): t_s (when t is set), yaw_rad, pitch_rad, roll_rad and, when
        cov is set, their standard deviations yaw_std_rad, pitch_std_rad, roll_std_rad.
        """
    def __eq__(self, other: object, /) -> bool: ...
    def __len__(self) -> int: ...
    @overload
    def __getitem__(self, key: SupportsIndex, /) -> _Float64Array: ...
    @overload
    def __getitem__(self, key: Union[slice, npt.ArrayLike], /) -> Attitude: ...
    def __iter__(self) -> Iterator[_Float64Array]: ...
    def __reduce__(self) -> Tuple[Any, Tuple[dict[str, Any]]]: ...

class RecordingArrays(dict[str, Any]):
    """What read_recording returns: a dict of NumPy arrays (see read_recording for its keys)
    that also gives them as pandas tables.

    It is a dict (rec["t"], rec.keys(), ...; it pickles as one), with to_dataframe() for the
    frames' or the gyro's columns.
    """

    def to_dataframe(self, stream: str = "frames") -> Any:
        """The arrays as a pandas DataFrame (pandas is imported here; it is not a dependency:
        ImportError without it).

        stream: "frames" (default), one row per frame with a pose: t_s, stamp_ns, yaw_rad,
        pitch_rad, roll_rad, their standard deviations yaw_std_rad, pitch_std_rad, roll_std_rad
        (from euler_cov), qw, qx, qy, qz (quaternion), x_mm, y_mm, z_mm (position) and chi2; or
        "gyro", one row per gyro sample: t_s, stamp_ns, gyro_x_raw, gyro_y_raw, gyro_z_raw (the raw
        output, its own units) and invalid. t_s is the same time axis as t and gyro_t.
        """

def read_recording(
    path: _PathLike,
    rig: Optional[_PathLike] = None,
    topics: Union[str, Iterable[str], None] = None,
    start: Optional[int] = None,
    end: Optional[int] = None,
    *,
    cameras: Optional[Iterable[Camera]] = None,
    epoch_ns: Optional[int] = None,
    progress: _Progress = None,
) -> RecordingArrays:
    """Reads a recording of the rig, or an attitude result, into NumPy arrays.

    path: an MCAP file (str or os.PathLike), either
    - a recording of the rig (camera images, a gyro on sensor_msgs/msg/Imu): with `rig` the
      frames are computed from the images (spot detection, association, triangulation, optimal
      attitude: what `gyrocal attitude` does), and the gyro is read from the rig's gyro topic;
      without a rig only the gyro is read (the file's one sensor_msgs/msg/Imu topic);
    - an attitude result (the MCAP written by `gyrocal attitude`, topics /gyrocal/...): the
      frames are read back from it (rig and cameras are not needed); it has no gyro.

    rig: None or the rig file (TOML, str or os.PathLike); its cameras' calibration files are
    used unless `cameras` is given.
    topics: None (everything that applies), a topic name or a list of them: only these are
    read (e.g. the gyro's alone, to skip the images); each must be in the file, and the
    attitude needs every camera's topic.
    start, end: None or log times (int, ns, the recorder's clock, inclusive): only messages
    logged within are read.

    Keyword-only:
    - cameras: None or the rig's cameras (a sequence of Camera, rig order), e.g. calibrated in
      Python, instead of the rig's calibration files.
    - epoch_ns: None or the epoch (int, ns) of the times in seconds; default the first frame's
      stamp, else the first gyro sample's (read an attitude result and its recording with one
      epoch_ns to put their times on one axis; with a simulation's sim["epoch_ns"], t is on
      the axis of its motion_t).
    - progress: None, a callable called as progress(done, total) with the share of the
      recording's log time processed in permille (total 1000; on the calling thread, about
      every 50 ms while the images are processed, and once at the end), or True for a tqdm
      bar (tqdm is optional: without it, a UserWarning and no bar).

    Returns a RecordingArrays, a dict of new arrays (with to_dataframe()). Per frame with a
    pose (N, in stamp order): stamp_ns (N,)
    int64 header stamps (ns, camera clock), t (N,) float64 (s, stamp_ns - epoch_ns), spots
    (N, 4, 3) [A1, A2, B1, B2] in the world frame (mm), spot_cov (N, 4, 3, 3) (mm^2), euler
    (N, 3) [yaw, pitch, roll] (rad, eq. 2; see euler_to_matrix), euler_cov (N, 3, 3) (rad^2,
    NaN at gimbal lock), quaternion (N, 4) [w, x, y, z] of the world-to-body matrix,
    rotation_cov (N, 3, 3) the body-frame rotation error's covariance (rad^2), position (N, 3)
    the model's origin (mm), position_cov (N, 3, 3) (mm^2), chi2 (N,) of the attitude fit
    (NaN if not stored). Frames without a pose: skipped_stamp_ns (K,) int64 and
    skipped_reason (list of K str). The gyro (G samples, stamp order; empty without one):
    gyro_topic (str or None), gyro_stamp_ns (G,) int64 (ns, gyro clock), gyro_t (G,) float64
    (s, gyro_stamp_ns - epoch_ns), gyro (G, 3) the raw angular_velocity, gyro_invalid (G,)
    bool (not finite). Also source ("recording" or "attitude"), path, epoch_ns (int) and
    summary (the pipeline's frame counts as a dict, or None when it did not run).

    t, euler, euler_cov, gyro_t and gyro go straight into calibrate_gyro. Raises
    FileNotFoundError for a missing file, ValueError for invalid arguments, an unreadable or
    malformed file (naming the file, topic and message) or a rig that does not fit. Runs on
    worker threads without the GIL (the pipeline runs on every core); Ctrl-C raises
    KeyboardInterrupt within about 50 ms of the frame in hand.
    """

def simulate(
    path: _PathLike,
    *,
    duration: float = 10.0,
    rate: float = 200.0,
    seed: int = 1,
    gyro: Optional[str] = None,
    gyro_rate: Optional[float] = None,
    gyro_clock_offset: Optional[float] = None,
    bin: int = 1,
    rig: Optional[_PathLike] = None,
    noise: bool = True,
    frames_per_marker: int = 1,
    spot_sigma_mm: Optional[float] = None,
    spot_electrons: Optional[float] = None,
    speckle_contrast: float = 0.0,
    speckle_grain_px: float = 1.0,
    speckle_f_number: Optional[float] = None,
    laser_wavelength_nm: Optional[float] = None,
    speckle_per_frame: bool = False,
    background_ramp_dn: float = 0.0,
    room_light_dn: float = 0.0,
    ghost_fraction: float = 0.0,
    ghost_blur: float = 1.5,
    blooming: bool = False,
    beam_footprint: bool = False,
    overwrite: bool = False,
    progress: _Progress = None,
) -> dict[str, Any]:
    """Simulates the rig and writes a recording of it, returning the truth.

    The simulator renders the cameras' images of a calibration sequence (one lit marker per
    frame) and then of the moving model's four laser spots, with shot and read noise, into an
    MCAP recording (ROS 2 sensor_msgs/msg/Image; the gyro, if any, on sensor_msgs/msg/Imu), as
    `gyrocal simulate` does (docs/simulator.md). Beside `path` (say run.mcap) it writes the
    truth (run.truth.json), the rig it used (run.rig.toml) and its true cameras
    (run.<camera id>.json), so that read_recording(path, rig=...) processes it like a real
    recording.

    path: the recording to write (str or os.PathLike, conventionally *.mcap).

    Keyword-only:
    - duration: length of the spot sequence (s, default 10), after the calibration sequence.
    - rate: camera frame rate (Hz, default 200).
    - seed: seed of the motion, the noise and the drawn gyro errors (int, default 1).
    - gyro: None (default, no gyro), "consumer", "tactical" or "navigation": a gyro of that
      grade with its errors (K, bias, G) drawn for the seed, its noise, quantisation and range.
    - gyro_rate: its sample rate (Hz; default the preset's 400).
    - gyro_clock_offset: its clock offset (s, added to a gyro stamp to give camera time;
      default 0.0123).
    - bin: bin the paper rig's pixels bin x bin (int, default 1): smaller images over the same
      field of view, faster to simulate and to process.
    - rig: None (the paper's rig) or a rig file (TOML) whose cameras have calibration files
      (their true models); bin must then be 1.
    - noise: render shot and read noise (default True).
    - frames_per_marker: frames each calibration marker stays lit (default 1; 0: no
      calibration sequence).
    - spot_sigma_mm, spot_electrons: a laser spot's size on its screen (mm) and its signal in
      an image (electrons); default the simulator's (15 mm, 75 000 e-).
    - What real spots do (docs/simulator.md; the defaults render clean spots in a dark room):
      speckle_contrast (0: smooth; 0.2 to 0.6 on a matte screen) and speckle_grain_px (px,
      default 1), or speckle_f_number (the lens' working f-number, which gives each camera's
      contrast and grain on its pixels) with laser_wavelength_nm (default 650);
      speckle_per_frame (a new pattern every frame, as a rotating diffuser gives; default one
      fixed to each camera's view of its screen); background_ramp_dn (a background rising this
      much across each image, DN); room_light_dn (a lit room: an ambient quarter of it and
      three lamps' glows peaking at up to it, DN); ghost_fraction (each spot's lens ghost, this
      fraction of its light) and ghost_blur (its size over the spot's, default 1.5); blooming
      (a CCD's: charge beyond a pixel's full well spills along its column; the rig written
      says blooming = true); beam_footprint (spots as the beams' oblique footprints).
    - overwrite: replace existing files (default False).
    - progress: None, a callable called as progress(done, total) with the frames written and
      the frames in all (on the calling thread, about every 50 ms while it runs, and once at
      the end), or True for a tqdm bar (tqdm is optional: without it, a UserWarning and no
      bar).

    Returns a dict. Files: recording, truth_file, rig, camera_files (str paths). The rig:
    seed, camera_ids (list of str), cameras (list of the true Camera), separation (the beams'
    separation, mm), epoch_ns (int, the stamp of the recording's first frame, the calibration
    sequence's). Per spot frame (N): stamp_ns (N,) int64 header stamps (ns, camera clock),
    motion_t (N,) the motion's time (s, stamp_ns - epoch_ns: read_recording(...,
    epoch_ns=sim["epoch_ns"]) puts its t on this axis), euler (N, 3) the true [yaw, pitch, roll]
    (rad, eq. 2), rate_body (N, 3) the true body rate (rad/s, body axes), position (N, 3) the
    model's origin (mm), spots (N, 4, 3) the true [A1, A2, B1, B2] on the screens' planes (mm),
    on_screen (N, 4) bool. Per calibration frame (M): marker_stamp_ns (M,) int64, marker_id
    (M,) int64, marker_world (M, 3) the lit marker (mm), marker_pixels {camera id: (M, 2) its
    ideal pixel, NaN where the camera does not see it}. gyro: None, or a dict of the simulated
    gyro: topic, K (3, 3), bias (3,), G (3, 3) (the error model of calibrate_gyro, in rad/s,
    rad/s per rad/s and rad/s per m/s^2), time_offset (s), rate_hz, arw (rad/sqrt(s)),
    bias_instability (rad/s), bias_correlation (s), rrw (rad/s/sqrt(s)), lsb, range (rad/s),
    gravity (m/s^2), and per sample (S): stamp_ns (S,) int64 (gyro clock), rate_body (S, 3)
    the true rate it measures, ideal (S, 3) its noise-free output.

    Match frames with read_recording's by stamp_ns. Raises FileExistsError naming an existing
    file unless overwrite (before simulating), ValueError for invalid options (naming them).
    Runs on a worker thread without the GIL; Ctrl-C raises KeyboardInterrupt within about
    50 ms of the frame being rendered, and the files not yet in place are not written (an
    interrupted run leaves no recording behind).
    """

def _panic_for_test(detached: bool = False) -> None: ...
