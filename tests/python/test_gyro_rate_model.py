"""The rate model's further terms from Python: gyrocal.calibrate_gyro recovers a gyro's
scale-factor asymmetry and nonlinearity, names the parameters the motion separates poorly,
states the motion's range, and the results round-trip through to_dict, pickle and gyro.json
(including one written before these terms existed)."""

import math
import pickle
from pathlib import Path

import numpy as np
import pytest

import gyrocal
from test_gyro import (
    BIAS_TRUE,
    DT_TRUE,
    GRAVITY,
    GYRO_RATE,
    GYRO_SIGMA,
    K_TRUE,
    body_rate,
    simulate,
)

DEG = math.pi / 180.0
REPO = Path(__file__).resolve().parents[2]

# A MEMS gyro's asymmetry (2 A / K of 1000 to 2000 ppm) and nonlinearity (8 to 10 ppm per deg/s,
# 0.1 to 0.15 ppm per (deg/s)^2): raw units per rad/s, (rad/s)^2, (rad/s)^3.
A_TRUE = np.array([500e-6, -700e-6, 1000e-6])
N2_TRUE = np.array([10.0, -10.0, 8.0]) * 1e-6 / DEG
N3_TRUE = np.array([-0.1, 0.15, 0.1]) * 1e-6 / DEG**2
TERMS = ["K", "bias", "G", "time_offset", "asymmetry", "nonlinearity"]


@pytest.fixture(scope="module")
def data():
    t_att, euler, euler_cov, t_gyro, gyro = simulate(seed=3)
    w = body_rate(t_gyro + DT_TRUE)
    gyro = gyro + A_TRUE * np.abs(w) + N2_TRUE * w**2 + N3_TRUE * w**3
    return t_att, euler, euler_cov, t_gyro, gyro


@pytest.fixture(scope="module")
def fit(data):
    t_att, euler, euler_cov, t_gyro, gyro = data
    return gyrocal.calibrate_gyro(
        t_att,
        euler,
        t_gyro,
        gyro,
        euler_cov=euler_cov,
        terms=TERMS,
        rate_noise_psd=GYRO_SIGMA**2 / GYRO_RATE,
    )


def test_the_further_terms_are_recovered(fit):
    assert fit.terms == tuple(TERMS)
    names = list(fit.parameter_names)
    assert len(names) == 52 and fit.covariance.shape == (52, 52)
    sd = np.sqrt(np.diag(fit.covariance))
    for key, truth, first in [
        ("asymmetry", A_TRUE, "A1"),
        ("nonlinearity_quadratic", N2_TRUE, "N2_1"),
        ("nonlinearity_cubic", N3_TRUE, "N3_1"),
    ]:
        est = getattr(fit, key)
        i = names.index(first)
        np.testing.assert_array_equal(fit.std[key], sd[i : i + 3])
        z = (est - truth) / sd[i : i + 3]
        assert np.all(np.abs(z) < 4.5), (key, z)
        assert np.all(np.abs(truth) > 4.0 * sd[i : i + 3]), (key, truth, sd[i : i + 3])
    z = (fit.K - K_TRUE) / fit.std["K"]
    assert np.all(np.abs(z) < 4.5), z
    # Not estimated: zero with zero std.
    assert np.all(fit.G2 == 0.0) and fit.G2.shape == (3, 5)
    assert np.all(fit.std["G2"] == 0.0)


def test_separation_and_the_motions_range(fit):
    sep = fit.separation
    assert sep.shape == (52,)
    names = list(fit.parameter_names)
    assert sep[names.index("br1")] == 0.0
    assert 0.0 < sep[names.index("K11")] <= 1.0
    # The bias and the g-sensitivity to f_z: a free swing's tilts barely separate them.
    poor = {name: (share, partner, rho) for name, share, partner, rho in fit.poorly_separated}
    for i in (1, 2, 3):
        share, partner, rho = poor[f"b{i}"]
        assert share < 0.01 and partner == f"G{i}3" and abs(rho) > 0.99, poor[f"b{i}"]
    r = fit.motion_range
    assert r["rate"].shape == (3, 2) and r["force"].shape == (3, 2)
    assert np.all(r["rate"][:, 0] < 0) and np.all(r["rate"][:, 1] > 0)
    assert np.all(np.abs(r["force"]) <= GRAVITY * (1 + 1e-9))


def test_the_static_model_is_biased_by_the_terms_it_leaves_out(data):
    t_att, euler, euler_cov, t_gyro, gyro = data
    static = gyrocal.calibrate_gyro(
        t_att, euler, t_gyro, gyro, euler_cov=euler_cov, rate_noise_psd=GYRO_SIGMA**2 / GYRO_RATE
    )
    # In units of the fit's covariance model, before its check of the residuals' correlation
    # from frame to frame grew it: the left-out terms' misfit is correlated in time, and the
    # check takes it for correlated attitude errors (the grown uncertainty covers the bias).
    grown = static.autocorrelation
    z = np.concatenate(
        [
            ((static.K - K_TRUE) / (static.std["K"] / grown[:9].reshape(3, 3))).ravel(),
            (static.bias - BIAS_TRUE) / (static.std["bias"] / grown[9:12]),
        ]
    )
    assert np.max(np.abs(z)) > 5.0, z
    assert np.max(grown) > 1.0
    assert static.chi2 / static.dof > 1.02


def test_the_further_terms_round_trip(fit):
    back = gyrocal.GyroCalibration.from_dict(fit.to_dict())
    assert back == fit
    assert pickle.loads(pickle.dumps(fit)) == fit
    d = fit.to_dict()
    assert len(d["separation"]) == 52 and d["motion_range"]["rate_rad_s"]
    assert "asymmetry" in repr(fit) and "G2" not in repr(fit)


def test_a_dict_from_before_the_further_terms_reads(fit):
    d = fit.to_dict()
    for key in ("asymmetry", "nonlinearity_quadratic", "nonlinearity_cubic", "G2", "separation", "motion_range"):
        del d[key]
    d["terms"] = ["K", "bias", "G", "time_offset"]
    d["covariance"] = [row[:28] for row in d["covariance"][:28]]
    d["parameter_names"] = d["parameter_names"][:28]
    old = gyrocal.GyroCalibration.from_dict(d)
    assert old.covariance.shape == (52, 52) and np.all(old.covariance[28:] == 0.0)
    assert old.separation is None and old.motion_range is None and old.poorly_separated == ()
    np.testing.assert_array_equal(old.asymmetry, np.zeros(3))


def test_a_gyro_json_from_before_the_further_terms_loads():
    old = gyrocal.GyroCalibration.load(REPO / "tests/data/gyro-reports/before-rate-terms.json")
    assert old.terms == ("K", "bias", "G", "time_offset")
    assert old.covariance.shape == (52, 52)
    assert old.std_total is not None and np.all(old.std_total["asymmetry"] == 0.0)


def test_the_dataframe_has_the_further_terms_units(fit):
    pytest.importorskip("pandas")
    df = fit.to_dataframe()
    assert df.loc["A1", "unit"] == "raw/(rad/s)" and df.loc["A1", "estimated"]
    assert df.loc["N3_2", "unit"] == "raw/(rad/s)^3"
    assert df.loc["D1xy", "unit"] == "raw/(m/s^2)^2" and not df.loc["D1xy", "estimated"]


def test_unknown_terms_name_the_new_ones(data):
    t_att, euler, euler_cov, t_gyro, gyro = data
    with pytest.raises(ValueError, match='"asymmetry", "nonlinearity", "G2"'):
        gyrocal.calibrate_gyro(t_att, euler, t_gyro, gyro, terms=["K", "skew"])
