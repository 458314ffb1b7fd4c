"""Tests of gyrocal.triangulate, gyrocal.attitude and the Euler/quaternion conversions of eq. (2).

Run after installing the wheel:  python -m pytest tests/python -q
"""

import math

import numpy as np
import pytest

import gyrocal
from gyrocal import Camera, Sensor

DEG = math.pi / 180.0
HALF_DISTANCE_MM = 3500.0
ALPHA, BETA = 5 * DEG, -5 * DEG


def random_angles(rng, n):
    yaw = rng.uniform(-math.pi, math.pi, n)
    pitch = rng.uniform(-0.49 * math.pi, 0.49 * math.pi, n)
    roll = rng.uniform(-math.pi, math.pi, n)
    return yaw, pitch, roll


# Euler angles, matrices, quaternions


def test_euler_matrix_round_trip_and_orthonormality():
    rng = np.random.default_rng(1)
    for yaw, pitch, roll in zip(*random_angles(rng, 200)):
        b = gyrocal.euler_to_matrix(yaw, pitch, roll)
        assert b.shape == (3, 3) and b.dtype == np.float64
        np.testing.assert_allclose(b @ b.T, np.eye(3), atol=1e-14)
        assert np.linalg.det(b) == pytest.approx(1.0, abs=1e-14)
        back = gyrocal.matrix_to_euler(b)
        assert isinstance(back, tuple) and all(isinstance(v, float) for v in back)
        np.testing.assert_allclose(back, (yaw, pitch, roll), atol=1e-12)


def test_euler_matrix_vectorised():
    rng = np.random.default_rng(2)
    yaw, pitch, roll = (a.reshape(5, 4) for a in random_angles(rng, 20))
    b = gyrocal.euler_to_matrix(yaw, pitch, roll)
    assert b.shape == (5, 4, 3, 3)
    np.testing.assert_array_equal(b[2, 3], gyrocal.euler_to_matrix(yaw[2, 3], pitch[2, 3], roll[2, 3]))
    angles = gyrocal.matrix_to_euler(b.reshape(20, 3, 3))
    assert angles.shape == (20, 3)
    np.testing.assert_allclose(angles, np.stack([yaw, pitch, roll], -1).reshape(20, 3), atol=1e-12)
    q = gyrocal.euler_to_quaternion(yaw, pitch, roll)
    assert q.shape == (5, 4, 4)
    np.testing.assert_allclose(gyrocal.quaternion_to_euler(q), np.stack([yaw, pitch, roll], -1), atol=1e-12)


def test_eq2_at_a_known_pose():
    # yaw = pitch = 0: B is a rotation about y by roll, B = [[c, 0, s], [0, 1, 0], [-s, 0, c]].
    g = 0.3
    c, s = math.cos(g), math.sin(g)
    b = gyrocal.euler_to_matrix(0.0, 0.0, g)
    np.testing.assert_allclose(b, [[c, 0, s], [0, 1, 0], [-s, 0, c]], atol=1e-15)
    # Positive roll raises x_d towards z_w: B^T e_x has a positive z component.
    assert (b.T @ [1, 0, 0])[2] > 0
    # Pure yaw: turns about z_w (the model's x_d goes to [cos psi, sin psi, 0]).
    b = gyrocal.euler_to_matrix(0.4, 0.0, 0.0)
    np.testing.assert_allclose(b.T @ [1, 0, 0], [math.cos(0.4), math.sin(0.4), 0], atol=1e-15)
    assert gyrocal.matrix_to_euler(np.eye(3)) == (0.0, 0.0, 0.0)


def test_quaternion_matches_matrix():
    rng = np.random.default_rng(3)
    for yaw, pitch, roll in zip(*random_angles(rng, 50)):
        w, x, y, z = q = gyrocal.euler_to_quaternion(yaw, pitch, roll)
        assert q.shape == (4,) and w >= 0
        assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-15)
        r = np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
            ]
        )
        np.testing.assert_allclose(r, gyrocal.euler_to_matrix(yaw, pitch, roll), atol=1e-14)
        back = gyrocal.quaternion_to_euler(q * 3.0)  # normalised first
        np.testing.assert_allclose(back, (yaw, pitch, roll), atol=1e-12)


def test_conversion_errors():
    with pytest.raises(ValueError, match="same shape"):
        gyrocal.euler_to_matrix([0.1, 0.2], [0.0], 0.0)
    with pytest.raises(ValueError, match="pitch.*not finite"):
        gyrocal.euler_to_matrix(0.0, math.nan, 0.0)
    with pytest.raises(ValueError, match="yaw.*real numbers"):
        gyrocal.euler_to_quaternion("a", 0.0, 0.0)
    with pytest.raises(ValueError, match=r"m must have shape \(3, 3\)"):
        gyrocal.matrix_to_euler(np.eye(4))
    with pytest.raises(ValueError, match="not a rotation"):
        gyrocal.matrix_to_euler(2 * np.eye(3))
    with pytest.raises(ValueError, match=r"m\[1\] is not a rotation"):
        gyrocal.matrix_to_euler([np.eye(3), np.diag([1.0, 1.0, -1.0])])
    with pytest.raises(ValueError, match="m has a non-finite"):
        gyrocal.matrix_to_euler(np.full((3, 3), np.nan))
    with pytest.raises(ValueError, match="quaternion has norm 0"):
        gyrocal.quaternion_to_euler([0, 0, 0, 0])
    with pytest.raises(ValueError, match=r"q must have shape \(4,\)"):
        gyrocal.quaternion_to_euler([1, 0, 0])


# Attitude


def make_spots(yaw, pitch, roll, origin=(10.0, -20.0, 30.0), h=50.0, alpha=ALPHA, beta=BETA):
    """Noise-free spots [A1, A2, B1, B2] on the screens x = -+3500 mm (the core's geometry)."""
    b = gyrocal.euler_to_matrix(yaw, pitch, roll)
    origin = np.asarray(origin, float)
    through = [origin + h * b.T @ [0, 0, 1], origin]  # beam A, beam B
    spots = []
    for angle, p0 in zip((alpha, beta), through):
        d = b.T @ [math.cos(angle), math.sin(angle), 0.0]
        t = sorted((x - p0[0]) / d[0] for x in (-HALF_DISTANCE_MM, HALF_DISTANCE_MM))
        spots += [p0 + ti * d for ti in t]
    return np.array(spots)


POSES = [(0.0, 0.0, 0.0), (3 * DEG, -2 * DEG, 1.5 * DEG), (-10 * DEG, 5 * DEG, -20 * DEG), (0.2, 0.1, 0.3)]


@pytest.mark.parametrize("method", ["optimal", "paper"])
def test_attitude_noise_free_round_trip(method):
    truth = np.array(POSES)
    spots = np.stack([make_spots(*p) for p in POSES])
    assert spots.shape == (len(POSES), 4, 3)
    # For a level model A1 is on screen 1.
    assert spots[0, 0, 0] == pytest.approx(-HALF_DISTANCE_MM)
    angles, cov = gyrocal.attitude(spots, ALPHA, BETA, method=method, sigma=0.1)
    assert angles.shape == (len(POSES), 3) and cov.shape == (len(POSES), 3, 3)
    np.testing.assert_allclose(angles, truth, atol=1e-9)
    for c in cov:
        np.testing.assert_allclose(c, c.T, rtol=1e-9, atol=1e-20)
        assert np.all(np.linalg.eigvalsh(c) > 0)


def test_attitude_methods_agree_and_cov_scales():
    spots = np.stack([make_spots(*p) for p in POSES])
    a_opt, c_opt = gyrocal.attitude(spots, ALPHA, BETA, sigma=0.1)
    a_pap, c_pap = gyrocal.attitude(spots, ALPHA, BETA, method="paper", sigma=0.1)
    np.testing.assert_allclose(a_opt, a_pap, atol=1e-9)
    # Level model: the two estimators coincide to first order, so do their covariances.
    np.testing.assert_allclose(c_opt[0], c_pap[0], rtol=1e-6)
    # spot_cov = sigma^2 I is the same as sigma; covariance scales with sigma^2.
    spot_cov = np.broadcast_to(0.01 * np.eye(3), (len(POSES), 4, 3, 3))
    a2, c2 = gyrocal.attitude(spots, ALPHA, BETA, spot_cov=spot_cov)
    np.testing.assert_allclose(a2, a_opt, atol=1e-12)
    np.testing.assert_allclose(c2, c_opt, rtol=1e-9)
    _, c3 = gyrocal.attitude(spots, ALPHA, BETA, sigma=0.2)
    np.testing.assert_allclose(c3, 4 * c_opt, rtol=1e-9)


def test_attitude_recovers_truth_with_noise_within_cov():
    rng = np.random.default_rng(4)
    truth = np.array([2 * DEG, 1 * DEG, -3 * DEG])
    clean = make_spots(*truth)
    spots = clean + rng.normal(0, 0.2, (500, 4, 3))
    angles, cov = gyrocal.attitude(spots, ALPHA, BETA, sigma=0.2)
    err = angles - truth
    # Mean within 5 standard errors, spread consistent with the stated covariance.
    std = np.sqrt(np.diagonal(cov[0]))
    assert np.all(np.abs(err.mean(0)) < 5 * std / math.sqrt(len(spots)))
    np.testing.assert_allclose(err.std(0), std, rtol=0.15)


def test_attitude_errors():
    spots = np.stack([make_spots(*p) for p in POSES])
    with pytest.raises(ValueError, match=r"spots must have shape \(N, 4, 3\)"):
        gyrocal.attitude(spots[:, :3], ALPHA, BETA, sigma=0.1)
    with pytest.raises(ValueError, match=r"spots must have shape"):
        gyrocal.attitude(spots[0], ALPHA, BETA, sigma=0.1)
    bad = spots.copy()
    bad[2, 3, 1] = np.nan
    with pytest.raises(ValueError, match=r"spots\[2, 3\] \(frame 2, spot B2\).*non-finite"):
        gyrocal.attitude(bad, ALPHA, BETA, sigma=0.1)
    with pytest.raises(ValueError, match='unknown method "triad".*"optimal" or "paper"'):
        gyrocal.attitude(spots, ALPHA, BETA, method="triad", sigma=0.1)
    with pytest.raises(ValueError, match="not both"):
        gyrocal.attitude(spots, ALPHA, BETA, sigma=0.1, spot_cov=np.zeros((4, 4, 3, 3)) + np.eye(3))
    with pytest.raises(ValueError, match="give sigma"):
        gyrocal.attitude(spots, ALPHA, BETA)
    with pytest.raises(ValueError, match="sigma is -1"):
        gyrocal.attitude(spots, ALPHA, BETA, sigma=-1.0)
    with pytest.raises(ValueError, match=r"spot_cov must have shape \(4, 4, 3, 3\)"):
        gyrocal.attitude(spots, ALPHA, BETA, spot_cov=np.eye(3))
    with pytest.raises(ValueError, match="parallel"):
        gyrocal.attitude(spots, ALPHA, ALPHA, sigma=0.1)
    with pytest.raises(ValueError, match="not finite"):
        gyrocal.attitude(spots, math.nan, BETA, sigma=0.1)
    # A frame whose beam A spots are swapped fails, naming the frame.
    bad = spots.copy()
    bad[1, [0, 1]] = bad[1, [1, 0]]
    with pytest.raises(ValueError, match=r"spots\[1\] \(frame 1\): beam [AB] .*wrong order"):
        gyrocal.attitude(bad, ALPHA, BETA, sigma=0.1)
    # A non-positive-definite spot covariance: the core's message, with the frame.
    cov = np.broadcast_to(0.01 * np.eye(3), (4, 4, 3, 3)).copy()
    cov[3, 0] = -np.eye(3)
    with pytest.raises(ValueError, match=r"spots\[3\] \(frame 3\): the covariance of spot A1"):
        gyrocal.attitude(spots, ALPHA, BETA, spot_cov=cov)


# Triangulation


@pytest.fixture(scope="module")
def sensor():
    return Sensor(576, 576, 0.023, 0.023, 576, 384)


def look_at(sensor, centre, target=(0.0, 0.0, 0.0), f=16.0):
    """A camera at `centre` looking at `target` (camera x right, y down, z forward)."""
    centre = np.asarray(centre, float)
    z = np.asarray(target, float) - centre
    z /= np.linalg.norm(z)
    x = np.cross([0.0, 0.0, -1.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    rotation = np.array([x, y, z])
    return Camera(sensor, f, 1e-4, 287.5, 191.5, 1.0, rotation, -rotation @ centre)


@pytest.fixture(scope="module")
def cameras(sensor):
    return [look_at(sensor, (-700.0, -2000.0, 300.0)), look_at(sensor, (800.0, -2100.0, 200.0))]


POINTS = np.array([[30.0, 20.0, -10.0], [-100.0, 50.0, 80.0], [0.0, 0.0, 0.0]])


def observe(cameras, points):
    return np.stack([cam.project(points) for cam in cameras], axis=1)  # (N, C, 2)


@pytest.mark.parametrize("method", ["linear", "optimal"])
def test_triangulate_round_trip(cameras, method):
    pixels = observe(cameras, POINTS)
    assert pixels.shape == (3, 2, 2)
    points = gyrocal.triangulate(cameras, pixels, method=method)
    assert points.shape == (3, 3) and points.dtype == np.float64
    np.testing.assert_allclose(points, POINTS, atol=1e-6)
    # Any sequence of cameras works, and a list of lists of pixels.
    points = gyrocal.triangulate(tuple(cameras), pixels.tolist(), method=method)
    np.testing.assert_allclose(points, POINTS, atol=1e-6)


def test_triangulate_cov(cameras):
    pixels = observe(cameras, POINTS)
    points, cov = gyrocal.triangulate(cameras, pixels, return_cov=True)
    np.testing.assert_allclose(points, POINTS, atol=1e-6)
    assert cov.shape == (3, 3, 3)
    for c in cov:
        np.testing.assert_allclose(c, c.T, rtol=1e-9, atol=1e-15)
        assert np.all(np.linalg.eigvalsh(c) > 0)
    _, cov2 = gyrocal.triangulate(cameras, pixels, return_cov=True, sigma_px=0.2)
    np.testing.assert_allclose(cov2, 4 * cov, rtol=1e-9)
    # No spots: empty outputs of the right shapes.
    p0, c0 = gyrocal.triangulate(cameras, np.zeros((0, 2, 2)), return_cov=True)
    assert p0.shape == (0, 3) and c0.shape == (0, 3, 3)


def test_triangulate_on_a_plane(cameras):
    plane = ((0.0, 0.0, -10.0), (0.0, 0.0, 2.0))
    point = np.array([[30.0, 20.0, -10.0]])
    pixels = observe(cameras, point)
    for method in ("linear", "optimal"):
        p = gyrocal.triangulate(cameras, pixels, method=method, plane=plane)
        np.testing.assert_allclose(p, point, atol=1e-6)
    # With a plane one camera is enough; the covariance has no extent along the normal.
    p, cov = gyrocal.triangulate(cameras[:1], pixels[:, :1], return_cov=True, plane=plane)
    np.testing.assert_allclose(p, point, atol=1e-6)
    assert abs(cov[0, 2, 2]) < 1e-12 * np.trace(cov[0])


def test_triangulate_errors(cameras):
    pixels = observe(cameras, POINTS)
    with pytest.raises(ValueError, match=r"image_points must have shape \(N, 2, 2\)"):
        gyrocal.triangulate(cameras, pixels[:, 0])
    with pytest.raises(ValueError, match=r"image_points must have shape \(N, 3, 2\)"):
        gyrocal.triangulate(cameras + cameras[:1], pixels)
    bad = pixels.copy()
    bad[1, 0, 1] = np.nan
    with pytest.raises(ValueError, match=r"image_points\[1, 0\] \(spot 1, camera 0\) is not finite"):
        gyrocal.triangulate(cameras, bad)
    with pytest.raises(ValueError, match='unknown method "dlt".*"optimal" or "linear"'):
        gyrocal.triangulate(cameras, pixels, method="dlt")
    with pytest.raises(ValueError, match="linear method has no covariance"):
        gyrocal.triangulate(cameras, pixels, method="linear", return_cov=True)
    with pytest.raises(ValueError, match=r"cameras\[1\] must be a gyrocal.Camera"):
        gyrocal.triangulate([cameras[0], "camera"], pixels)
    with pytest.raises(ValueError, match="cameras must be a sequence"):
        gyrocal.triangulate(3, pixels)
    with pytest.raises(ValueError, match="cameras: 1 observation"):
        gyrocal.triangulate(cameras[:1], pixels[:, :1])
    with pytest.raises(ValueError, match="sigma_px"):
        gyrocal.triangulate(cameras, pixels, sigma_px=0.0)
    with pytest.raises(ValueError, match="plane must be None or a pair"):
        gyrocal.triangulate(cameras, pixels, plane=(0.0, 0.0, 1.0))
    with pytest.raises(ValueError, match=r"plane\[1\] \(normal\) must have shape \(3,\)"):
        gyrocal.triangulate(cameras, pixels, plane=((0, 0, 0), (0, 1)))
    with pytest.raises(ValueError, match="plane.*normal is zero"):
        gyrocal.triangulate(cameras, pixels, plane=((0, 0, 0), (0, 0, 0)))
    # The same camera twice: parallel rays; the failing spot is named.
    same = [cameras[0], cameras[0]]
    px = np.stack([pixels[:, 0], pixels[:, 0]], axis=1)
    for method in ("linear", "optimal"):
        with pytest.raises(ValueError, match=r"image_points\[0\]: spot 0 cannot be triangulated: .*parallel"):
            gyrocal.triangulate(same, px, method=method)
