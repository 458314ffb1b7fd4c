"""Interop: gyrocal.Attitude (serialisation, conversions), scipy's Rotation conventions
(quaternion order, body-to-world sense) and OpenCV's camera model (projectPoints against
Camera.project within the stated approximation). scipy and OpenCV are optional: their tests
run when they are installed (tests/python/requirements.txt installs both)."""

import json
import math
import pickle

import numpy as np
import pytest

import gyrocal
from test_camera import WILLSON_CENTRE, load

DEG = math.pi / 180
ANGLES = np.array([[0.3, -0.2, 0.4], [-2.5, 1.1, -0.7], [1.9, -1.3, 2.8], [0.0, 0.0, 0.0]])


def body_to_world(euler):
    e = np.asarray(euler)
    return np.swapaxes(gyrocal.euler_to_matrix(e[..., 0], e[..., 1], e[..., 2]), -1, -2)


def quat_to_matrix_xyzw(q):
    """Rotation matrix of a scalar-last unit quaternion (the formula scipy uses)."""
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


# --- scipy's quaternion without scipy ----------------------------------------------------


def test_scipy_quat_is_the_body_to_world_quaternion_scalar_last():
    q = gyrocal.euler_to_scipy_quat(ANGLES[:, 0], ANGLES[:, 1], ANGLES[:, 2])
    assert q.shape == (4, 4)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-15)
    assert np.all(q[:, 3] >= 0)
    for qi, m in zip(q, body_to_world(ANGLES)):
        np.testing.assert_allclose(quat_to_matrix_xyzw(qi), m, atol=1e-14)
    # The conjugate of euler_to_quaternion's [w, x, y, z], reordered.
    w, x, y, z = gyrocal.euler_to_quaternion(*ANGLES[1])
    np.testing.assert_array_equal(gyrocal.euler_to_scipy_quat(*ANGLES[1]), [-x, -y, -z, w])
    with pytest.raises(ValueError, match="yaw, pitch and roll must have the same shape"):
        gyrocal.euler_to_scipy_quat([0.1, 0.2], [0.0, 0.0, 0.0], 0.0)
    with pytest.raises(ValueError, match="roll is not finite"):
        gyrocal.euler_to_scipy_quat(0.1, 0.2, math.nan)


# --- scipy -------------------------------------------------------------------------------


def test_scipy_rotation_round_trip():
    Rotation = pytest.importorskip("scipy.spatial.transform").Rotation
    r = gyrocal.euler_to_scipy(ANGLES[:, 0], ANGLES[:, 1], ANGLES[:, 2])
    assert isinstance(r, Rotation) and len(r) == 4
    np.testing.assert_allclose(r.as_matrix(), body_to_world(ANGLES), atol=1e-14)
    # apply maps body coordinates to world ones: the nose x_d of a level model yawed 90 deg
    # points along world y.
    nose = gyrocal.euler_to_scipy(math.pi / 2, 0.0, 0.0).apply([1.0, 0.0, 0.0])
    np.testing.assert_allclose(nose, [0.0, 1.0, 0.0], atol=1e-15)
    back = gyrocal.scipy_to_euler(r)
    np.testing.assert_allclose(back, ANGLES, atol=1e-12)
    one = gyrocal.scipy_to_euler(Rotation.from_quat(gyrocal.euler_to_scipy_quat(*ANGLES[0])))
    assert isinstance(one, tuple) and np.allclose(one, ANGLES[0], atol=1e-12)
    with pytest.raises(ValueError, match="rotation must be a scipy.spatial.transform.Rotation; got str"):
        gyrocal.scipy_to_euler("yaw")


def test_attitude_to_scipy():
    pytest.importorskip("scipy")
    att = gyrocal.Attitude(ANGLES)
    r = att.to_scipy()
    np.testing.assert_allclose(r.as_matrix(), np.swapaxes(att.matrix, 1, 2), atol=1e-14)
    np.testing.assert_allclose(r.as_quat(canonical=True), att.scipy_quat(), atol=1e-14)
    again = gyrocal.Attitude.from_scipy(r, t=[0.0, 0.1, 0.2, 0.3])
    np.testing.assert_allclose(again.euler, ANGLES, atol=1e-12)
    assert again.cov is None and again.t.shape == (4,)


# --- gyrocal.Attitude ----------------------------------------------------------------------


def test_attitude_series():
    cov = np.stack([np.diag([1e-10, 2e-10, 3e-10])] * 4)
    cov[2] = np.nan  # e.g. gimbal lock, as attitude() returns it
    att = gyrocal.Attitude(ANGLES, cov, t=np.arange(4) * 0.01)
    assert len(att) == 4 and "Attitude(n=4" in repr(att)
    np.testing.assert_array_equal(att.euler, ANGLES)
    np.testing.assert_array_equal(att.cov, cov)
    np.testing.assert_allclose(att.matrix, gyrocal.euler_to_matrix(ANGLES[:, 0], ANGLES[:, 1], ANGLES[:, 2]))
    np.testing.assert_allclose(att.quaternion, gyrocal.euler_to_quaternion(ANGLES[:, 0], ANGLES[:, 1], ANGLES[:, 2]))
    # Serialisation: exact, NaN included.
    assert gyrocal.Attitude.from_dict(att.to_dict()) == att
    assert pickle.loads(pickle.dumps(att)) == att
    assert att != gyrocal.Attitude(ANGLES, cov)  # no times
    assert att != gyrocal.Attitude(ANGLES + 1e-15, cov, t=np.arange(4) * 0.01)
    plain = gyrocal.Attitude(ANGLES.tolist())
    assert plain.cov is None and plain.t is None
    assert gyrocal.Attitude.from_dict(json.loads(json.dumps(plain.to_dict()))) == plain
    # Fortran order and lists read the same.
    assert gyrocal.Attitude(np.asfortranarray(ANGLES)) == plain
    # From attitude()'s result.
    single = gyrocal.Attitude([0.1, 0.2, 0.3])
    assert len(single) == 1 and single.euler.shape == (1, 3)
    empty = gyrocal.Attitude.from_dict({"euler": [], "cov": None, "t": []})
    assert len(empty) == 0 and empty.t.shape == (0,)


@pytest.mark.parametrize(
    "args, kwargs, message",
    [
        ((np.zeros((4, 2)),), {}, r"euler must have shape \(N, 3\)"),
        ((ANGLES * np.nan,), {}, r"euler\[0\] is not finite"),
        ((ANGLES,), dict(cov=np.zeros((3, 3, 3))), r"cov must have shape \(4, 3, 3\) like euler"),
        ((ANGLES,), dict(t=np.zeros(3)), r"t must have shape \(4,\) like euler"),
        ((ANGLES,), dict(t=[0, 1, math.inf, 3]), r"t\[2\] is not finite"),
        ((ANGLES.astype(complex),), {}, "euler must hold real numbers"),
    ],
)
def test_attitude_errors_name_the_argument(args, kwargs, message):
    with pytest.raises(ValueError, match=message):
        gyrocal.Attitude(*args, **kwargs)


def test_attitude_from_dict_errors():
    with pytest.raises(ValueError, match="attitude dict has no key 'euler'"):
        gyrocal.Attitude.from_dict({"cov": None})
    with pytest.raises(ValueError, match="attitude dict has an unknown key 'yaw'"):
        gyrocal.Attitude.from_dict({"euler": [[0, 0, 0]], "yaw": 1})
    with pytest.raises(ValueError, match=r"attitude dict\['t'\] must have shape \(1,\)"):
        gyrocal.Attitude.from_dict({"euler": [[0, 0, 0]], "t": [1, 2]})
    with pytest.raises(ValueError, match="read_recording dict has no key 'euler_cov'"):
        gyrocal.Attitude.from_recording({"euler": ANGLES, "t": np.arange(4)})


# --- OpenCV ------------------------------------------------------------------------------


def test_opencv_project_points_matches_within_the_stated_error():
    cv2 = pytest.importorskip("cv2")
    world, image = load("ncc_cd.dat")
    sensor = gyrocal.Sensor(576, 576, 0.023, 0.023, 576, 384)
    cam = gyrocal.calibrate_tsai(world, image, sensor, centre=WILLSON_CENTRE)
    cv = cam.to_opencv()
    rvec, _ = cv2.Rodrigues(cam.rotation)
    projected, _ = cv2.projectPoints(world, rvec, cam.translation, cv["camera_matrix"], cv["dist_coeffs"])
    diff = np.abs(projected.reshape(-1, 2) - cam.project(world))
    assert diff.max() <= cv["max_error_px"] + 1e-9
    assert cv["max_error_px"] < 0.01
    # OpenCV's undistortPoints inverts its model: back to the ideal normalised coordinates.
    ideal = cv2.undistortPoints(cam.project(world).reshape(-1, 1, 2), cv["camera_matrix"], cv["dist_coeffs"])
    cam_pts = world @ cam.rotation.T + cam.translation
    np.testing.assert_allclose(ideal.reshape(-1, 2), cam_pts[:, :2] / cam_pts[:, 2:], atol=1e-4)
    back, err = gyrocal.Camera.from_opencv(sensor, cv["camera_matrix"], cv["dist_coeffs"], cam.rotation, cam.translation)
    assert err < 0.01 and np.abs(back.project(world) - cam.project(world)).max() < 0.02


def test_opencv_approximation_grows_with_the_distortion():
    """The stated max_error_px is what OpenCV's model really gives, for a strong distortion."""
    cv2 = pytest.importorskip("cv2")
    sensor = gyrocal.Sensor(576, 576, 0.023, 0.023, 576, 384)
    errors = []
    for kappa1 in (-2e-4, -2e-3, -8e-3):
        cam = gyrocal.Camera(sensor, 16.0, kappa1, 288.0, 192.0, 1.0, np.eye(3), [0.0, 0.0, 1000.0])
        cv = cam.to_opencv()
        u, v = np.meshgrid(np.linspace(0, 575, 40), np.linspace(0, 383, 30))
        pixels = np.stack([u.ravel(), v.ravel()], axis=1)
        origins, dirs = cam.back_project(pixels)
        world = origins + dirs * (1000.0 / dirs[:, 2:])
        projected, _ = cv2.projectPoints(world, np.zeros(3), cam.translation, cv["camera_matrix"], cv["dist_coeffs"])
        err = np.abs(projected.reshape(-1, 2) - pixels).max()
        assert err <= cv["max_error_px"] + 1e-6
        errors.append(cv["max_error_px"])
    assert errors[0] < errors[1] < errors[2]
