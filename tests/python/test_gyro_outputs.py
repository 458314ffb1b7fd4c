"""gyrocal.calibrate_gyro on the outputs real gyros give: counts, volts and deg/s, swapped and
mirrored axes, clocks seconds apart; and what it says when the result cannot be trusted. The
recording is test_gyro's (a smooth attitude at 100 Hz with 5 arcsec of noise, a 400 Hz gyro with
known errors), 30 s of it."""

import math

import numpy as np
import pytest

import gyrocal
from test_gyro import (
    ATT_RATE,
    BIAS_TRUE,
    DT_TRUE,
    G_TRUE,
    GYRO_RATE,
    K_TRUE,
    STATIC,
    simulate,
)

DEG = math.pi / 180.0
COUNTS = 131.0 / DEG  # a MEMS part's counts per rad/s (131 per deg/s)
VOLTS = 0.0067 / DEG  # 6.7 mV per deg/s
SWAP_XY = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
MIRROR_Y = np.diag([1.0, -1.0, 1.0])
MIRROR_Z = np.diag([1.0, 1.0, -1.0])


@pytest.fixture(scope="module")
def run():
    t_att, euler, euler_cov, t_gyro, gyro = simulate()
    m, k = int(30 * ATT_RATE), int(31 * GYRO_RATE)
    return t_att[:m], euler[:m], euler_cov[:m], t_gyro[:k], gyro[:k]


def z_scores(res, a, c, shift):
    """Each default parameter's error over its std, against the truth seen through the output
    map `gyro' = a gyro + c` with the gyro's clock moved by `shift`."""
    truth = np.concatenate(
        [(a @ K_TRUE).ravel(), a @ BIAS_TRUE + c, (a @ G_TRUE).ravel(), [DT_TRUE - shift]]
    )
    est = np.concatenate([res.K.ravel(), res.bias, res.G.ravel(), [res.time_offset]])
    std = np.sqrt(np.diag(res.covariance))[:STATIC]
    return dict(zip(res.parameter_names, (est - truth) / std))


@pytest.mark.parametrize(
    "a, c, shift",
    [
        pytest.param(COUNTS * np.eye(3), np.array([3.0, -2.0, 5.0]), 0.0, id="counts"),
        pytest.param(VOLTS * np.eye(3), np.full(3, 2.5), 0.0, id="volts-about-2.5V"),
        pytest.param(np.eye(3) / DEG, np.zeros(3), 0.0, id="deg-per-s"),
        pytest.param(0.1 * np.eye(3), np.zeros(3), 0.0, id="x0.1"),
        pytest.param(500.0 * np.eye(3), np.zeros(3), 0.0, id="x500"),
        pytest.param(1e6 * np.eye(3), np.zeros(3), 0.0, id="x1e6"),
        pytest.param(SWAP_XY, np.zeros(3), 0.0, id="x-and-y-swapped"),
        pytest.param(MIRROR_Z, np.zeros(3), 0.0, id="z-mirrored"),
        pytest.param(-np.eye(3), np.zeros(3), 0.0, id="output-negated"),
        pytest.param(np.eye(3), np.zeros(3), 1.0, id="clocks-1s-apart"),
        pytest.param(COUNTS * MIRROR_Y, np.zeros(3), -1.7, id="counts-y-mirrored-1.7s-apart"),
    ],
)
def test_any_unit_sign_axis_order_and_clock_is_calibrated(run, a, c, shift):
    t_att, euler, euler_cov, t_gyro, gyro = run
    res = gyrocal.calibrate_gyro(
        t_att, euler, t_gyro + shift, gyro @ a.T + c, euler_cov=euler_cov
    )
    z = z_scores(res, a, c, shift)
    assert max(abs(v) for v in z.values()) < 5.0, z


def test_a_16_bit_gyro_in_counts_mirrored_with_a_distant_clock_matches_rad_s(run):
    t_att, euler, euler_cov, t_gyro, gyro = run
    a, c, shift = COUNTS * MIRROR_Y, np.array([12.0, -7.0, 3.0]), 2.3
    counts = np.round(gyro @ a.T + c)
    assert np.abs(counts).max() < 32767  # within 16 bits: nothing saturates here
    res = gyrocal.calibrate_gyro(t_att, euler, t_gyro - shift, counts, euler_cov=euler_cov)
    ref = gyrocal.calibrate_gyro(t_att, euler, t_gyro, gyro, euler_cov=euler_cov)
    z = z_scores(res, a, c, -shift)
    assert max(abs(v) for v in z.values()) < 5.0, z
    # The same accuracy as in rad/s: K's standard deviations, per rad/s, within 10 %.
    ratio = res.std["K"] / COUNTS / ref.std["K"]
    assert np.all((0.9 < ratio) & (ratio < 1.1)), ratio
    assert 0.9 < res.std["time_offset"] / ref.std["time_offset"] < 1.1
    # Taken back to rad/s, the counts' K is the rad/s one to within half a standard deviation.
    back = np.linalg.inv(a) @ res.K
    assert np.all(np.abs(back - ref.K) < 0.5 * ref.std["K"]), (back - ref.K) / ref.std["K"]


def test_an_output_that_does_not_follow_the_motion_is_an_error(run):
    t_att, euler, euler_cov, t_gyro, gyro = run
    noise = np.random.default_rng(3).standard_normal(gyro.shape)
    with pytest.raises(ValueError, match="does not follow the attitude's rates"):
        gyrocal.calibrate_gyro(t_att, euler, t_gyro, noise, euler_cov=euler_cov)


def test_the_offset_search_can_be_bounded_and_centred(run):
    t_att, euler, euler_cov, t_gyro, gyro = run
    # Clocks 100 s apart: found over the whole overlap...
    res = gyrocal.calibrate_gyro(t_att, euler, t_gyro + 100.0, gyro, euler_cov=euler_cov)
    assert abs(res.time_offset - (DT_TRUE - 100.0)) < 1e-3
    # ...not within +-0.5 s of 0, which is an error naming the overlap...
    with pytest.raises(ValueError, match="overlap by less than a quarter"):
        gyrocal.calibrate_gyro(
            t_att, euler, t_gyro + 100.0, gyro, euler_cov=euler_cov, max_time_offset=0.5
        )
    # ...and found within +-0.5 s of -100 s.
    res = gyrocal.calibrate_gyro(
        t_att, euler, t_gyro + 100.0, gyro, euler_cov=euler_cov,
        time_offset=-100.0, max_time_offset=0.5,
    )
    assert abs(res.time_offset - (DT_TRUE - 100.0)) < 1e-3
    with pytest.raises(ValueError, match="max_time_offset"):
        gyrocal.calibrate_gyro(t_att, euler, t_gyro, gyro, max_time_offset=-1.0)
