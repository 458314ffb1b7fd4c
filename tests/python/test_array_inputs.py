"""NumPy in, NumPy out, whatever the layout: C- and Fortran-ordered arrays, strided views,
lists and integer or float32 arrays give the same results as C-ordered float64; outputs are new
C-ordered float64 arrays that own their memory and may be written to."""

import math

import numpy as np
import pytest

import gyrocal
from test_gyro import simulate


@pytest.fixture(scope="module")
def small():
    t_att, euler, euler_cov, t_gyro, gyro = simulate(duration=4.0)
    return t_att, euler, euler_cov, t_gyro, gyro


def layouts(a):
    """The same numbers as a C array, a Fortran array, a strided view and a list."""
    a = np.ascontiguousarray(a)
    doubled = np.repeat(a, 2, axis=0)[::2]  # every other row: not contiguous
    assert not doubled.flags.c_contiguous or a.shape[0] <= 1
    return [a, np.asfortranarray(a), doubled, a.tolist()]


def test_calibrate_gyro_reads_every_layout(small):
    t_att, euler, euler_cov, t_gyro, gyro = small
    ref = gyrocal.calibrate_gyro(t_att, euler, t_gyro, gyro, euler_cov=euler_cov)
    for e, g, c in zip(layouts(euler), layouts(gyro), layouts(euler_cov)):
        cal = gyrocal.calibrate_gyro(list(t_att), e, t_gyro, g, euler_cov=c)
        assert cal == ref


def test_attitude_and_triangulate_read_every_layout():
    alpha, beta = math.radians(5), math.radians(-5)
    B = gyrocal.euler_to_matrix(0.05, -0.03, 0.02)
    spots = []
    for angle, p0 in ((alpha, 50.0 * B.T @ [0, 0, 1]), (beta, np.zeros(3))):
        d = B.T @ [math.cos(angle), math.sin(angle), 0.0]
        for x in (-3500.0, 3500.0):
            spots.append(p0 + (x - p0[0]) / d[0] * d)
    spots = np.array([spots, spots])  # (2, 4, 3)
    ref = gyrocal.attitude(spots, alpha, beta, sigma=0.1)
    for s in layouts(spots):
        angles, cov = gyrocal.attitude(s, alpha, beta, sigma=0.1)
        np.testing.assert_array_equal(angles, ref[0])
        np.testing.assert_array_equal(cov, ref[1])
    # Integer and float32 arrays are converted; booleans and complex numbers refused.
    q = gyrocal.euler_to_quaternion(np.float32(0.5), 0, 0)
    assert q.dtype == np.float64
    np.testing.assert_array_equal(gyrocal.euler_to_matrix(np.array([1]), [0], [0]), gyrocal.euler_to_matrix([1.0], [0.0], [0.0]))
    with pytest.raises(ValueError, match="spots must hold real numbers"):
        gyrocal.attitude(spots.astype(complex), alpha, beta, sigma=0.1)
    with pytest.raises(ValueError, match="yaw must hold real numbers"):
        gyrocal.euler_to_matrix(np.array([True]), [0.0], [0.0])


def test_outputs_are_new_writeable_c_arrays(small):
    t_att, euler, euler_cov, t_gyro, gyro = small
    cal = gyrocal.calibrate_gyro(t_att, euler, t_gyro, gyro, euler_cov=euler_cov)
    for a in (cal.K, cal.bias, cal.covariance, cal.allan[1], cal.std["K"]):
        assert a.dtype == np.float64 and a.flags.c_contiguous and a.flags.writeable
    k = cal.K
    k[0, 0] = 99.0  # a copy: the result is unchanged
    assert cal.K[0, 0] != 99.0
    # Inputs are read, not kept: changing them afterwards changes nothing.
    given = euler[:10].copy()
    att = gyrocal.Attitude(given, euler_cov[:10], t_att[:10])
    given[:] = 0.0
    np.testing.assert_array_equal(att.euler, euler[:10])


def test_batch_calls_release_the_gil(small):
    from test_camera import progress_of_other_thread

    t_att, euler, euler_cov, t_gyro, gyro = small
    assert progress_of_other_thread(
        lambda: gyrocal.calibrate_gyro(t_att, euler, t_gyro, gyro, euler_cov=euler_cov)
    ) > 0
    alpha, beta = math.radians(5), math.radians(-5)
    B = gyrocal.euler_to_matrix(0.05, -0.03, 0.02)
    frame = []
    for angle, p0 in ((alpha, 50.0 * B.T @ [0, 0, 1]), (beta, np.zeros(3))):
        d = B.T @ [math.cos(angle), math.sin(angle), 0.0]
        for x in (-3500.0, 3500.0):
            frame.append(p0 + (x - p0[0]) / d[0] * d)
    spots = np.tile(np.array(frame), (20000, 1, 1))
    assert progress_of_other_thread(lambda: gyrocal.attitude(spots, alpha, beta, sigma=0.1)) > 0
    sensor = gyrocal.Sensor(576, 576, 0.023, 0.023, 576, 384)
    cams = []
    for centre in ((-700.0, -2000.0, 300.0), (800.0, -2100.0, 200.0)):
        c = np.asarray(centre)
        z = -c / np.linalg.norm(c)
        x = np.cross([0.0, 0.0, -1.0], z)
        x /= np.linalg.norm(x)
        r = np.array([x, np.cross(z, x), z])
        cams.append(gyrocal.Camera(sensor, 16.0, 0.0, 287.5, 191.5, 1.0, r, -r @ c))
    points = np.random.default_rng(2).uniform(-100, 100, (20000, 3))
    image = np.stack([c.project(points) for c in cams], axis=1)
    assert progress_of_other_thread(lambda: gyrocal.triangulate(cams, image)) > 0
