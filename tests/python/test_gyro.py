"""gyrocal.calibrate_gyro on a simulated recording: a smooth attitude at 100 Hz with 5 arcsec
of noise, and a 400 Hz gyro with known scale factors, misalignment, bias, g-sensitivity, clock
offset and white noise."""

import json
import math
import re

import numpy as np
import pytest

import gyrocal

DEG = math.pi / 180.0
ARCSEC = DEG / 3600.0
GRAVITY = 9.80665

ATT_RATE, GYRO_RATE, DURATION = 100.0, 400.0, 60.0
ATT_SIGMA = 5.0 * ARCSEC  # per Euler angle (rad)
GYRO_SIGMA = 2e-4  # white rate noise per gyro sample (rad/s)

K_TRUE = np.eye(3) + np.diag([300e-6, -300e-6, 200e-6]) + 1e-3 * np.array(
    [[0.0, 1.0, -0.8], [-0.6, 0.0, 0.9], [1.0, -0.7, 0.0]]
)
BIAS_TRUE = np.array([3.0, -2.0, 4.0]) * DEG / 3600.0  # deg/h in rad/s
G_TRUE = 1e-5 * np.array([[2.0, -1.0, 0.5], [0.8, 1.5, -1.2], [-0.6, 0.9, 1.8]])
DT_TRUE = 0.0123  # gyro clock + DT_TRUE = camera clock (s)

# (amplitude deg, frequency Hz, phase rad) per angle: yaw +-30, pitch +-20, roll +-25 deg.
MOTION = {
    "yaw": [(18.0, 0.11, 0.3), (12.0, 0.37, 1.1)],
    "pitch": [(12.0, 0.17, 0.7), (8.0, 0.29, 2.0)],
    "roll": [(15.0, 0.13, 1.9), (10.0, 0.41, 0.4)],
}


def euler_at(t):
    """(N, 3) true [yaw, pitch, roll] (rad) at camera times t (s)."""
    t = np.asarray(t, float)
    return np.stack(
        [
            DEG * sum(a * np.sin(2 * np.pi * f * t + p) for a, f, p in MOTION[name])
            for name in ("yaw", "pitch", "roll")
        ],
        axis=-1,
    )


def matrices(t):
    e = euler_at(t)
    return gyrocal.euler_to_matrix(e[:, 0], e[:, 1], e[:, 2])


def body_rate(t, step=1e-5):
    """Body rate (rad/s) from [w x] = -dB/dt B^T, by central differences."""
    b = matrices(t)
    db = (matrices(t + step) - matrices(t - step)) / (2 * step)
    w = -db @ np.swapaxes(b, 1, 2)
    w = 0.5 * (w - np.swapaxes(w, 1, 2))
    return np.stack([w[:, 2, 1], w[:, 0, 2], w[:, 1, 0]], axis=-1)


def simulate(duration=DURATION, seed=1):
    """(t_att, euler, euler_cov, t_gyro, gyro) of a simulated recording."""
    rng = np.random.default_rng(seed)
    t_att = np.arange(int(duration * ATT_RATE)) / ATT_RATE
    euler = euler_at(t_att) + ATT_SIGMA * rng.standard_normal((t_att.size, 3))
    euler_cov = np.broadcast_to(ATT_SIGMA**2 * np.eye(3), (t_att.size, 3, 3)).copy()
    # The gyro runs from before the first attitude to after the last, on its own clock.
    t_gyro = -0.5 + np.arange(int((duration + 1.0) * GYRO_RATE)) / GYRO_RATE
    t_cam = t_gyro + DT_TRUE
    f = GRAVITY * matrices(t_cam)[:, :, 2]  # B [0, 0, g]
    gyro = (
        body_rate(t_cam) @ K_TRUE.T
        + BIAS_TRUE
        + f @ G_TRUE.T
        + GYRO_SIGMA * rng.standard_normal((t_gyro.size, 3))
    )
    return t_att, euler, euler_cov, t_gyro, gyro


@pytest.fixture(scope="module")
def data():
    return simulate()


@pytest.fixture(scope="module")
def fit(data):
    t_att, euler, euler_cov, t_gyro, gyro = data
    return gyrocal.calibrate_gyro(t_att, euler, t_gyro, gyro, euler_cov=euler_cov)


def truth_vector():
    return np.concatenate([K_TRUE.ravel(), BIAS_TRUE, G_TRUE.ravel(), [DT_TRUE]])


def estimate_vector(res):
    return np.concatenate([res.K.ravel(), res.bias, res.G.ravel(), [res.time_offset]])


# The parameters estimated by default, in the order of estimate_vector: K row-major, the
# bias, G row-major and the clock offset (the first 22 rows of covariance; the bias drift's
# terms follow and are not estimated unless asked for).
STATIC = 22


def static_std(res):
    """Standard deviations of the default parameters, in the order of estimate_vector."""
    assert res.parameter_names[STATIC - 1] == "dt"
    return np.sqrt(np.diag(res.covariance))[:STATIC]


def test_estimates_within_their_uncertainty(fit):
    est, std = estimate_vector(fit), static_std(fit)
    z = (est - truth_vector()) / std
    print("normalised errors:", dict(zip(fit.parameter_names, np.round(z, 2))))
    assert np.all(std > 0)
    assert np.all(np.abs(z) < 4.5), dict(zip(fit.parameter_names, z))
    # The uncertainty is small enough to matter: K to a few ppm, the offset to microseconds.
    assert fit.std["K"].max() < 2e-5
    assert fit.std["time_offset"] < 1e-4
    assert fit.terms == ("K", "bias", "G", "time_offset")
    assert 0.8 < fit.chi2 / fit.dof < 1.2
    assert fit.intervals == 5999 and fit.intervals_skipped == 0
    assert fit.dof == 3 * fit.intervals - 22
    assert fit.attitude_variance is None
    assert 0 < fit.residual_rms < 10 * ATT_SIGMA
    # The rate noise's PSD, against the gyro's white noise sigma^2 / rate: only loosely
    # determined (within a factor of about 2 over seeds), since per interval the attitude's
    # noise is a thousand times the gyro's.
    assert 0.25 < fit.rate_noise_psd / (GYRO_SIGMA**2 / GYRO_RATE) < 4.0


def test_std_covariance_and_names(fit):
    std = fit.std
    further = {"asymmetry", "nonlinearity_quadratic", "nonlinearity_cubic", "G2"}
    assert set(std) == {"K", "bias", "G", "time_offset"} | further
    assert all(np.all(std[k] == 0.0) for k in further)
    assert std["K"].shape == (3, 3) and std["G"].shape == (3, 3)
    assert std["bias"].shape == (3,) and isinstance(std["time_offset"], float)
    assert fit.K.shape == (3, 3) and fit.G.shape == (3, 3) and fit.bias.shape == (3,)
    cov = fit.covariance
    names = fit.parameter_names
    assert cov.shape == (len(names), len(names)) and np.allclose(cov, cov.T)
    assert len(names) >= STATIC and names[:3] == ("K11", "K12", "K13")
    assert names[9:12] == ("b1", "b2", "b3") and names[12] == "G11" and names[STATIC - 1] == "dt"
    # Rows and columns of the parameters not estimated are zero.
    assert np.all(cov[STATIC:] == 0) and np.all(cov[:, STATIC:] == 0)
    diag = np.sqrt(np.diag(cov))
    assert np.allclose(diag[:9], std["K"].ravel())
    assert np.allclose(diag[9:12], std["bias"])
    assert np.allclose(diag[12:21], std["G"].ravel())
    assert np.isclose(diag[21], std["time_offset"])


def test_terms_subset_fixes_the_others(data):
    t_att, euler, euler_cov, t_gyro, gyro = data
    # 20 s of the recording are enough here; the fixed terms' error goes into the residual.
    m, k = int(20 * ATT_RATE), int(21 * GYRO_RATE)
    res = gyrocal.calibrate_gyro(
        t_att[:m], euler[:m], t_gyro[:k], gyro[:k], euler_cov=euler_cov[:m],
        terms=["bias", "time_offset"],
    )
    assert res.terms == ("bias", "time_offset")
    assert np.array_equal(res.K, np.eye(3)) and np.array_equal(res.G, np.zeros((3, 3)))
    assert np.all(res.std["K"] == 0) and np.all(res.std["G"] == 0)
    assert np.all(res.std["bias"] > 0) and res.std["time_offset"] > 0
    cov = res.covariance
    fixed = list(range(9)) + list(range(12, 21))
    assert np.all(cov[fixed] == 0) and np.all(cov[:, fixed] == 0)
    assert res.dof == 3 * res.intervals - 4
    # The offset is still found to within a millisecond despite the unmodelled terms.
    assert abs(res.time_offset - DT_TRUE) < 1e-3

    only_k = gyrocal.calibrate_gyro(
        t_att[:m], euler[:m], t_gyro[:k], gyro[:k], euler_cov=euler_cov[:m], terms="K"
    )
    assert only_k.terms == ("K",) and only_k.time_offset == 0.0 and only_k.std["time_offset"] == 0.0
    assert np.all(only_k.bias == 0) and np.all(only_k.std["bias"] == 0)


def test_unknown_attitude_noise_is_estimated(data, fit):
    t_att, euler, _, t_gyro, gyro = data
    res = gyrocal.calibrate_gyro(t_att, euler, t_gyro, gyro)
    # The isotropic estimate is the mean of the body-frame variances, tr(C) / 3 = ATT_SIGMA^2.
    assert 0.8 < res.attitude_variance / ATT_SIGMA**2 < 1.25
    std = static_std(res)
    z = (estimate_vector(res) - truth_vector()) / std
    assert np.all(np.abs(z) < 4.5), dict(zip(res.parameter_names, z))
    # Nearly the same estimate as with the covariances given. The standard deviations scale
    # with the square root of the rate noise's PSD, which the fits determine only loosely.
    given = static_std(fit)
    assert np.all(np.abs(estimate_vector(res) - estimate_vector(fit)) < 3 * given)
    ratio = std / given
    assert np.all((ratio > 1 / 3) & (ratio < 3)), ratio
    assert res.to_dict()["attitude_variance"] == res.attitude_variance


def test_to_dict_is_json(fit):
    d = json.loads(json.dumps(fit.to_dict()))
    assert np.allclose(d["K"], fit.K) and np.allclose(d["bias"], fit.bias)
    assert np.allclose(d["G"], fit.G) and d["time_offset"] == fit.time_offset
    assert np.allclose(d["std"]["K"], fit.std["K"])
    assert d["std"]["time_offset"] == fit.std["time_offset"]
    assert np.allclose(d["covariance"], fit.covariance)
    assert d["parameter_names"] == list(fit.parameter_names)
    assert d["terms"] == ["K", "bias", "G", "time_offset"]
    for key in ("residual_rms", "rate_noise_psd", "chi2", "dof", "intervals", "intervals_skipped"):
        assert d[key] == getattr(fit, key), key
    assert d["attitude_variance"] is None
    taus, adev = fit.allan
    assert np.allclose(d["allan"]["taus"], taus) and np.allclose(d["allan"]["adev"], adev)
    assert "GyroCalibration(" in repr(fit)


def test_from_dict_and_pickle_are_exact(fit, data):
    import pickle

    d = fit.to_dict()
    back = gyrocal.GyroCalibration.from_dict(json.loads(json.dumps(d)))
    assert back == fit and back.to_dict() == d
    np.testing.assert_array_equal(back.covariance, fit.covariance)
    np.testing.assert_array_equal(back.allan[1], fit.allan[1])
    assert pickle.loads(pickle.dumps(fit)) == fit
    assert d["iterations"] > 0 and isinstance(d["coarse_time_offset"], float)
    # A different result differs.
    t_att, euler, euler_cov, t_gyro, gyro = data
    other = gyrocal.calibrate_gyro(t_att, euler, t_gyro, gyro, euler_cov=euler_cov, terms=["K", "time_offset"])
    assert other != fit
    assert gyrocal.GyroCalibration.from_dict(other.to_dict()) == other
    assert pickle.loads(pickle.dumps(other)).attitude_variance == other.attitude_variance


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda d: d.pop("K"), "gyro calibration dict: missing field `K`"),
        (lambda d: d.update(extra=1), "gyro calibration dict: unknown field `extra`"),
        (lambda d: d.update(K=[[1, 0], [0, 1]]), r"gyro calibration dict: K\[0\]: invalid length 2, expected an array of length 3"),
        (lambda d: d.update(terms=["K", "drift"]), r"dict\['terms'\]: names an unknown term \"drift\""),
        (lambda d: d.update(dof=-3), "dof: invalid value: integer `-3`"),
        (lambda d: d["allan"].update(taus=[1.0]), r"dict\['allan'\]: 1 taus but \d+ rows of adev"),
        (lambda d: d.update(time_offset="0"), "time_offset: invalid type: string"),
        (lambda d: d.update(bias=[0.0, float("nan"), 0.0]), r"dict\['bias'\]: holds NaN; it must be finite"),
    ],
)
def test_from_dict_errors_name_the_key(fit, edit, message):
    d = fit.to_dict()
    edit(d)
    with pytest.raises(ValueError, match=message):
        gyrocal.GyroCalibration.from_dict(d)
    with pytest.raises(ValueError, match="needs a dict"):
        gyrocal.GyroCalibration.from_dict([1, 2])


def test_allan_deviation_of_the_residual(fit):
    taus, adev = fit.allan
    assert taus.ndim == 1 and adev.shape == (taus.size, 3) and taus.size >= 8
    assert np.all(taus > 0) and np.all(np.diff(taus) > 0) and np.all(adev > 0)
    assert np.isclose(taus[0], 1.0 / ATT_RATE)
    # The residual angle is the attitude's white noise (Q about its per-axis sigma) plus the
    # gyro's angle random walk: sqrt(3 Q^2 / tau^2 + N^2 / tau), within the estimate's scatter.
    arw = GYRO_SIGMA / math.sqrt(GYRO_RATE)
    model = np.sqrt(3 * ATT_SIGMA**2 / taus**2 + arw**2 / taus)
    short = taus <= 1.0
    ratio = adev[short] / model[short, None]
    assert np.all((ratio > 0.6) & (ratio < 1.6)), ratio


def spoiled(array, index, value):
    out = np.array(array, float)
    out[index] = value
    return out


@pytest.fixture(scope="module")
def small(data):
    t_att, euler, euler_cov, t_gyro, gyro = data
    return t_att[:300], euler[:300], euler_cov[:300], t_gyro[:1300], gyro[:1300]


@pytest.mark.parametrize(
    "change, name",
    [
        (lambda a: {**a, "euler": a["euler"][:, :2]}, "euler"),
        (lambda a: {**a, "euler": a["euler"][:-1]}, "euler"),
        (lambda a: {**a, "t_att": spoiled(a["t_att"], 7, np.nan)}, "t_att[7]"),
        (lambda a: {**a, "t_att": a["t_att"][::-1].copy()}, "t_att[1]"),
        (lambda a: {**a, "t_gyro": spoiled(a["t_gyro"], 9, a["t_gyro"][8])}, "t_gyro[9]"),
        (lambda a: {**a, "t_gyro": a["t_gyro"][:, None]}, "t_gyro"),
        (lambda a: {**a, "gyro": spoiled(a["gyro"], (4, 1), np.nan)}, "gyro[4]"),
        (lambda a: {**a, "gyro": a["gyro"][:-2]}, "gyro"),
        (lambda a: {**a, "euler": spoiled(a["euler"], (3, 2), np.inf)}, "euler[3]"),
        (lambda a: {**a, "euler_cov": a["euler_cov"][:, :2]}, "euler_cov"),
        (lambda a: {**a, "euler_cov": -a["euler_cov"]}, "euler_cov[0]"),
        (lambda a: {**a, "euler": "not numbers"}, "euler"),
        (lambda a: {**a, "terms": ["K", "scale"]}, "terms"),
        (lambda a: {**a, "terms": []}, "terms"),
        (lambda a: {**a, "terms": 3}, "terms"),
        (lambda a: {**a, "gravity": -1.0}, "gravity"),
        (lambda a: {**a, "gravity": float("nan")}, "gravity"),
    ],
)
def test_bad_input_names_the_argument(small, change, name):
    t_att, euler, euler_cov, t_gyro, gyro = small
    args = dict(t_att=t_att, euler=euler, t_gyro=t_gyro, gyro=gyro, euler_cov=euler_cov)
    args = change(args)
    with pytest.raises(ValueError, match=re.escape(name)):
        gyrocal.calibrate_gyro(**args)


def test_streams_that_do_not_overlap_fail_with_the_core_message(small):
    # 100 s apart and the search bounded to +-0.5 s: they never overlap there (unbounded, the
    # search would find them; test_gyro_outputs).
    t_att, euler, euler_cov, t_gyro, gyro = small
    with pytest.raises(ValueError, match="overlap"):
        gyrocal.calibrate_gyro(
            t_att, euler, t_gyro + 100.0, gyro, euler_cov=euler_cov, max_time_offset=0.5
        )


def test_the_fit_checks_its_linear_regime(fit):
    # A minute of motion: the chi-square rises by 1 (to a few percent) at one standard
    # deviation either side, as a linear model's does.
    lin = fit.linearity
    assert lin["holds"] is True and lin["failure"] is None
    assert set(lin) == {"least_determined", "time_offset", "least_determined_by", "holds", "failure"}
    assert set(lin["least_determined_by"]) <= set(fit.parameter_names)
    for rise in [*lin["least_determined"], *lin["time_offset"]]:
        assert 0.9 < rise < 1.1, lin
    assert fit.to_dict()["linearity"] == lin


def hand_swing(seed, seconds=1.0, att_rate=120.0, gyro_rate=3000.0, att_sigma=0.5 * DEG):
    """A short record as a hand swing against motion capture gives: a second of a few-Hz swing
    at 120 Hz with 0.5 deg of attitude noise, and a 3 kHz gyro whose samples span the same
    second (no margin beyond the attitude's ends)."""
    rng = np.random.default_rng(seed)
    parts = {n: [(rng.uniform(10, 40), rng.uniform(0.4, 2.0), rng.uniform(0, 6.28)) for _ in range(3)]
             for n in ("yaw", "pitch", "roll")}

    def angles(t):
        return np.stack([DEG * sum(a * np.sin(2 * np.pi * f * t + p) for a, f, p in parts[n])
                         for n in ("yaw", "pitch", "roll")], -1)

    def mats(t):
        e = angles(t)
        return gyrocal.euler_to_matrix(e[:, 0], e[:, 1], e[:, 2])

    def rate(t, h=1e-5):
        b = mats(t)
        w = -(mats(t + h) - mats(t - h)) / (2 * h) @ np.swapaxes(b, 1, 2)
        return np.stack([w[:, 2, 1], w[:, 0, 2], w[:, 1, 0]], -1)

    k = np.eye(3) + 0.01 * rng.standard_normal((3, 3))
    bias = 0.5 * DEG * rng.standard_normal(3)
    g_sens = 1e-3 * rng.standard_normal((3, 3))
    dt = 0.004
    t_att = np.arange(int(seconds * att_rate)) / att_rate
    euler = angles(t_att) + att_sigma * rng.standard_normal((t_att.size, 3))
    t_gyro = np.arange(int(seconds * gyro_rate)) / gyro_rate
    t_cam = t_gyro + dt
    gyro = rate(t_cam) @ k.T + bias + GRAVITY * mats(t_cam)[:, :, 2] @ g_sens.T
    return t_att, euler, t_gyro, gyro + 0.05 * rng.standard_normal(gyro.shape)


def test_the_linear_regime_check_survives_a_gyro_that_ends_with_the_attitude():
    # The clock offset's standard deviation (7 ms) exceeds the four gyro periods by which the
    # samples must reach past an interval. Decided at the solution's offset alone, the check's
    # excursion along the offset lost the intervals at one end and its chi-square "rose" by
    # 0.009 (107 times off 1, which a rise at or below zero turned into "inf"). On one set of
    # intervals the rises are the chi-square's; the warning names the direction.
    t_att, euler, t_gyro, gyro = hand_swing(11)
    with pytest.warns(RuntimeWarning, match=r"along the (clock offset|least determined combination \(mostly \w+ and \w+\)) the chi-square rises"):
        cal = gyrocal.calibrate_gyro(t_att, euler, t_gyro, gyro, max_time_offset=0.1)
    lin = cal.linearity
    assert cal.std["time_offset"] > 0.004, cal.std["time_offset"]
    rises = [*lin["least_determined"], *lin["time_offset"]]
    assert all(0.5 < r < 2.0 for r in rises), lin
    assert lin["holds"] is False and lin["failure"] and set(lin["least_determined_by"]) <= set(cal.parameter_names)
    assert gyrocal.GyroCalibration.from_dict(cal.to_dict()) == cal


def test_a_record_too_short_for_its_uncertainties_warns(data):
    # Two seconds of this motion: the clock offset's standard deviation is milliseconds, over
    # which the residuals bend: the result comes with a warning and says so.
    t_att, euler, euler_cov, t_gyro, gyro = data
    keep_att, keep_gyro = t_att < 2.0, t_gyro < 2.5
    with pytest.warns(RuntimeWarning, match="linear regime"):
        short = gyrocal.calibrate_gyro(
            t_att[keep_att], euler[keep_att], t_gyro[keep_gyro], gyro[keep_gyro],
            euler_cov=euler_cov[keep_att],
        )
    assert short.linearity["holds"] is False
    assert max(short.linearity["time_offset"]) > 1.25 or min(short.linearity["time_offset"]) < 0.8


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda d: d.update(linearity=3), "linearity: invalid type: integer `3`, expected a dict of least_determined"),
        (lambda d: d["linearity"].pop("holds"), "linearity: missing field `holds`"),
        (lambda d: d["linearity"].update(least_determined=[1.0]), "linearity.least_determined: invalid length 1"),
        (lambda d: d["linearity"].update(time_offset="x"), "linearity.time_offset: invalid type: string"),
        (lambda d: d["linearity"].update(holds=1), "linearity.holds: invalid type: integer `1`, expected a boolean"),
        (lambda d: d["linearity"].update(extra=1), "linearity: unknown field `extra`"),
    ],
)
def test_linearity_from_dict_errors_name_the_key(fit, edit, message):
    d = fit.to_dict()
    edit(d)
    with pytest.raises(ValueError, match=message):
        gyrocal.GyroCalibration.from_dict(d)


def test_a_dict_from_before_the_linearity_check_reads(fit):
    d = fit.to_dict()
    del d["linearity"]
    assert gyrocal.GyroCalibration.from_dict(d).linearity is None


def test_result_is_immutable_and_not_constructible(fit):
    with pytest.raises(AttributeError):
        fit.time_offset = 0.0
    with pytest.raises(TypeError):
        gyrocal.GyroCalibration()
