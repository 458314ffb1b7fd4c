"""Tests of the gyrocal Python package (crates/gyrocal-py) against Willson's Tsai reference data.

Run after installing the wheel:  python -m pytest tests/python -q
"""

import copy
import json
import math
import pickle
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import gyrocal
from gyrocal import Camera, Sensor, calibrate_tsai

DATA = Path(__file__).parents[1] / "data" / "willson-tsai"
DEG = math.pi / 180.0

# Willson's full-optimisation result for ncc_cd.dat (ncc_cpcc.dat).
WILLSON = dict(f=69.974574, kappa1=-6.067097e-4, cx=262.410939, cy=212.453329, sx=1.000175)
WILLSON_T = (-100.268888, -85.323235, 1999.761873)
WILLSON_EULER_DEG = (29.993684, 1.001943, 2.005366)
WILLSON_RMS_PX = 0.08946
WILLSON_CENTRE = (258.0, 204.0)
BASIC_FIX = ["rotation", "tx", "ty", "cx", "cy", "sx"]


def load(name):
    data = np.loadtxt(DATA / name)
    assert data.shape[1] == 5
    return np.ascontiguousarray(data[:, :3]), np.ascontiguousarray(data[:, 3:])


@pytest.fixture(scope="module")
def star_i():
    """Photometrics Star I sensor of Willson's data."""
    return Sensor(576, 576, 0.023, 0.023, 576, 384)


@pytest.fixture(scope="module")
def ncc():
    return load("ncc_cd.dat")


@pytest.fixture(scope="module")
def cc():
    return load("cc_cd.dat")


@pytest.fixture(scope="module")
def willson_cam(ncc, star_i):
    world, image = ncc
    return calibrate_tsai(world, image, star_i, centre=WILLSON_CENTRE)


# --- reference results -----------------------------------------------------------------


def test_noncoplanar_matches_willson(willson_cam):
    c = willson_cam
    assert c.variant == "non-coplanar"
    assert c.is_calibrated
    assert c.rms_px <= WILLSON_RMS_PX
    assert c.stats["sse_px2"] <= 2.401149
    assert c.stats["n"] == 300 and c.n_points == 300 and c.n_rejected == 0
    assert set(c.std) == {
        "f", "kappa1", "cx", "cy", "sx", "tx", "ty", "tz", "rx", "ry", "rz", "tz_over_f"
    }
    for name, want in WILLSON.items():
        got, sd = getattr(c, name), c.std[name]
        assert sd > 0 and abs(got - want) <= sd, f"{name}: {got} vs Willson {want}, sd {sd}"
    for k, name in enumerate(["tx", "ty", "tz"]):
        assert abs(c.translation[k] - WILLSON_T[k]) <= c.std[name], name
    for got, want, name in zip(c.euler_angles(), WILLSON_EULER_DEG, ["rx", "ry", "rz"]):
        assert abs(got - want * DEG) <= c.std[name], name
    ratio = c.translation[2] / c.f
    assert abs(ratio - 28.58) < 0.01, ratio
    assert 0 < c.std["tz_over_f"] < 0.01
    assert c.free == ("rotation", "tx", "ty", "tz", "f", "kappa1", "cx", "cy", "sx")
    assert c.rejected.shape == (0,) and c.rejected.dtype == np.int64
    assert c.iterations >= 1
    assert c.sigma_px > 0


def test_calibration_attributes(willson_cam):
    c = willson_cam
    cov = c.covariance
    assert cov.shape == (11, 11) and cov.dtype == np.float64
    np.testing.assert_allclose(cov, cov.T, rtol=0, atol=1e-12 * np.abs(cov).max())
    assert np.all(np.linalg.eigvalsh(cov) > -1e-12 * np.abs(cov).max())
    assert gyrocal.COVARIANCE_PARAMETERS == (
        "wx", "wy", "wz", "tx", "ty", "tz", "f", "kappa1", "cx", "cy", "sx"
    )
    for name in ["f", "kappa1", "cx", "cy", "sx", "tx", "ty", "tz"]:
        i = gyrocal.COVARIANCE_PARAMETERS.index(name)
        assert math.isclose(math.sqrt(cov[i, i]), c.std[name], rel_tol=1e-12), name
    assert c.residuals.shape == (300, 2)
    assert math.isclose(
        math.sqrt(np.mean(np.sum(c.residuals**2, axis=1))), c.rms_px, rel_tol=1e-12
    )
    assert c.stats["rms_px"] == c.rms_px
    r = c.rotation
    assert r.shape == (3, 3) and c.translation.shape == (3,)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    # Arrays handed out are copies: changing them does not change the camera.
    r[0, 0] = 42.0
    assert c.rotation[0, 0] != 42.0
    init = c.initial_camera
    assert isinstance(init, Camera) and not init.is_calibrated and init.kappa1 == 0.0
    assert "non-coplanar" in repr(c) and "rms_px" in repr(c)


def test_default_centre_reaches_the_same_minimum(ncc, star_i, willson_cam):
    world, image = ncc
    c = calibrate_tsai(world, image, star_i)
    assert abs(c.f - willson_cam.f) < 1e-3 * willson_cam.std["f"]
    assert abs(c.rms_px - willson_cam.rms_px) < 1e-9


def test_coplanar_matches_willson(cc, star_i):
    world, image = cc
    c = calibrate_tsai(world, image, star_i, centre=WILLSON_CENTRE)
    assert c.variant == "coplanar"
    assert c.sx == 1.0 and c.std["sx"] == 0.0
    assert "sx" not in c.free
    assert 5.0 < c.std["f"] < 30.0
    assert abs(c.f - 257.13) <= c.std["f"], (c.f, c.std["f"])
    assert abs(c.translation[2] / c.f - 24.436) < 0.02
    assert c.stats["sse_px2"] <= 1.213781 + 1e-9
    # Forcing the variant that the data suggests gives the same camera.
    forced = calibrate_tsai(world, image, star_i, centre=WILLSON_CENTRE, coplanar=True)
    assert forced == c


def test_basic_stage_with_fixed_centre(ncc, star_i):
    world, image = ncc
    c = calibrate_tsai(world, image, star_i, centre=WILLSON_CENTRE, fix=BASIC_FIX)
    assert (c.cx, c.cy) == WILLSON_CENTRE
    assert abs(c.f - 68.1686) <= 0.005 * 68.1686, c.f
    assert c.free == ("tz", "f", "kappa1")
    assert c.std["cx"] == 0.0 and c.std["rx"] == 0.0 and c.std["f"] > 0.0
    # Held at the linear stage's values.
    init = c.initial_camera
    np.testing.assert_array_equal(c.rotation, init.rotation)
    assert c.sx == init.sx and c.translation[0] == init.translation[0]
    # The same through a dict: None holds the initial value, numbers hold the given value and
    # the given centre is also the linear stage's.
    by_dict = calibrate_tsai(
        world,
        image,
        star_i,
        fix={"rotation": None, "tx": None, "ty": None, "cx": 258, "cy": 204.0, "sx": None},
    )
    assert by_dict == c
    # Names are case-insensitive, and a tuple works as well as a list.
    assert calibrate_tsai(world, image, star_i, centre=WILLSON_CENTRE, fix=tuple(n.upper() for n in BASIC_FIX)) == c


def test_fix_values_are_held(ncc, star_i, willson_cam):
    world, image = ncc
    r = gyrocal.rotation_from_euler(*(a * DEG for a in WILLSON_EULER_DEG))
    c = calibrate_tsai(
        world, image, star_i, fix={"rotation": r, "f": 70.0, "kappa1": -6e-4, "sx": 1.0}
    )
    assert c.f == 70.0 and c.kappa1 == -6e-4 and c.sx == 1.0
    np.testing.assert_allclose(c.rotation, r, atol=1e-14)
    assert c.free == ("tx", "ty", "tz", "cx", "cy")
    assert c.std["f"] == 0.0 and c.std["cx"] > 0.0
    # A single name is accepted.
    single = calibrate_tsai(world, image, star_i, centre=WILLSON_CENTRE, fix="sx")
    assert single.free == ("rotation", "tx", "ty", "tz", "f", "kappa1", "cx", "cy")
    assert single.sx == single.initial_camera.sx


def test_robust_fit_rejects_outliers(ncc, star_i, willson_cam):
    world, image = ncc
    bad = [3, 77, 150, 221, 298]
    corrupted = image.copy()
    corrupted[bad] += np.array([15.0, -9.0])
    c = calibrate_tsai(world, corrupted, star_i, centre=WILLSON_CENTRE, robust=("cauchy", 0.3))
    assert list(c.rejected) == bad and c.n_rejected == len(bad)
    assert c.stats["n"] == 300 - len(bad)
    assert abs(c.f - willson_cam.f) < 0.5 * willson_cam.std["f"]
    assert c.rms_px < 0.1
    # Residuals cover every point, outliers included.
    assert np.all(np.linalg.norm(c.residuals[bad], axis=1) > 10.0)
    huber = calibrate_tsai(
        world, corrupted, star_i, centre=WILLSON_CENTRE, robust=("Huber", 0.3), reject_px=2.0
    )
    assert list(huber.rejected) == bad
    # Without a robust loss the outliers spoil the fit.
    plain = calibrate_tsai(world, corrupted, star_i, centre=WILLSON_CENTRE)
    assert plain.rms_px > 1.0 and plain.rejected.size == 0


# --- model methods ---------------------------------------------------------------------


def test_project_reproduces_residuals(ncc, willson_cam):
    world, image = ncc
    c = willson_cam
    px = c.project(world)
    assert px.shape == (300, 2) and px.dtype == np.float64
    np.testing.assert_array_equal(px - image, c.residuals)
    single = c.project(world[7])
    assert single.shape == (2,)
    np.testing.assert_array_equal(single, px[7])
    assert c.project(np.zeros((0, 3))).shape == (0, 2)


def test_back_project_and_undistort_invert_project(ncc, willson_cam):
    world, _ = ncc
    c = willson_cam
    px = c.project(world)
    origins, dirs = c.back_project(px)
    assert origins.shape == (300, 3) and dirs.shape == (300, 3)
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=1), 1.0, atol=1e-14)
    np.testing.assert_allclose(origins, np.tile(c.centre_in_world, (300, 1)), atol=1e-9)
    v = world - origins
    along = np.sum(v * dirs, axis=1)
    assert np.all(along > 0)
    off = np.linalg.norm(v - dirs * along[:, None], axis=1)
    assert off.max() < 1e-6, off.max()
    # undistort gives the pinhole image f Xc / Zc, f Yc / Zc (mm).
    pc = world @ c.rotation.T + c.translation
    ideal = c.f * pc[:, :2] / pc[:, 2:3]
    np.testing.assert_allclose(c.undistort(px), ideal, atol=1e-9)
    o1, d1 = c.back_project(px[0])
    assert o1.shape == (3,) and d1.shape == (3,)


def test_euler_angles_round_trip(willson_cam):
    c = willson_cam
    angles = c.euler_angles()
    assert len(angles) == 3
    np.testing.assert_allclose(gyrocal.rotation_from_euler(*angles), c.rotation, atol=1e-14)


def test_uncalibrated_camera(star_i, willson_cam):
    w = willson_cam
    c = Camera(star_i, w.f, w.kappa1, w.cx, w.cy, w.sx, w.rotation, w.translation)
    assert not c.is_calibrated
    for name in [
        "rms_px", "std", "residuals", "covariance", "stats", "variant", "rejected", "sigma_px",
        "free", "iterations", "n_points", "n_rejected", "initial_camera",
    ]:
        assert getattr(c, name) is None, name
    assert c.sensor == star_i
    assert (c.f, c.kappa1, c.cx, c.cy, c.sx) == (w.f, w.kappa1, w.cx, w.cy, w.sx)
    np.testing.assert_array_equal(c.rotation, w.rotation)
    np.testing.assert_array_equal(c.project([[10.0, 10.0, 0.0]]), w.project([[10.0, 10.0, 0.0]]))
    assert c != w  # w carries calibration results
    assert Camera.from_dict({k: v for k, v in w.to_dict().items() if k != "calibration"}) == c
    # Lists work for rotation and translation too.
    assert Camera(star_i, w.f, w.kappa1, w.cx, w.cy, w.sx, w.rotation.tolist(), list(w.translation)) == c


def test_opencv_and_camera_info(star_i, willson_cam):
    c = willson_cam
    cv = c.to_opencv()
    assert cv["camera_matrix"].shape == (3, 3) and cv["dist_coeffs"].shape == (5,)
    assert cv["max_error_px"] < 0.01
    assert cv["width"] == 576 and cv["height"] == 384
    k = cv["camera_matrix"]
    assert math.isclose(k[0, 0], c.f * c.sx / star_i.dpx, rel_tol=1e-15)
    assert math.isclose(k[1, 1], c.f / star_i.dpy, rel_tol=1e-15)
    assert (k[0, 2], k[1, 2]) == (c.cx, c.cy)
    back, err = Camera.from_opencv(star_i, k, cv["dist_coeffs"], c.rotation, c.translation)
    assert err < 0.01
    assert math.isclose(back.f, c.f, rel_tol=1e-12) and math.isclose(back.sx, c.sx, rel_tol=1e-12)
    assert abs(back.kappa1 - c.kappa1) < 1e-2 * abs(c.kappa1)
    info = c.to_camera_info()
    assert info["distortion_model"] == "plumb_bob"
    assert len(info["d"]) == 5 and len(info["k"]) == 9 and len(info["r"]) == 9 and len(info["p"]) == 12
    assert info["k"][0] == k[0, 0] and info["p"][10] == 1.0
    assert (info["width"], info["height"]) == (576, 384)
    json.dumps(info)


# --- serialisation ---------------------------------------------------------------------


def test_dict_round_trip_is_exact(willson_cam):
    c = willson_cam
    d = c.to_dict()
    assert d["model"] == "tsai"
    assert d["f_mm"] == c.f and d["cx_px"] == c.cx
    assert d["sensor"] == c.sensor.to_dict()
    cal = d["calibration"]
    assert cal["variant"] == "non-coplanar" and len(cal["residuals"]) == 300
    back = Camera.from_dict(d)
    assert back == c
    assert back.to_dict() == d
    np.testing.assert_array_equal(back.covariance, c.covariance)
    np.testing.assert_array_equal(back.residuals, c.residuals)
    assert back.std == c.std and back.stats == c.stats
    assert back.initial_camera == c.initial_camera
    # Only built-ins: JSON text round-trips exactly too.
    text = json.dumps(d)
    assert Camera.from_dict(json.loads(text)) == c


def test_dict_round_trip_with_rejection(ncc, star_i):
    world, image = ncc
    corrupted = image.copy()
    corrupted[[5, 50]] += 20.0
    c = calibrate_tsai(world, corrupted, star_i, robust=("huber", 0.5))
    assert list(c.rejected) == [5, 50]
    d = c.to_dict()
    assert d["calibration"]["rejection"]["limit_px"] == 1.5
    assert Camera.from_dict(json.loads(json.dumps(d))) == c
    assert pickle.loads(pickle.dumps(c)) == c


def test_sensor_round_trips(star_i):
    d = star_i.to_dict()
    assert d == {"ncx": 576.0, "nfx": 576.0, "dx": 0.023, "dy": 0.023, "width": 576, "height": 384}
    assert Sensor.from_dict(d) == star_i
    assert pickle.loads(pickle.dumps(star_i)) == star_i
    assert hash(Sensor(576, 576, 0.023, 0.023, 576, 384)) == hash(star_i)
    assert len({star_i, Sensor(576.0, 576.0, 0.023, 0.023, 576, 384)}) == 1
    assert star_i != Sensor(576, 576, 0.023, 0.0231, 576, 384)
    assert repr(star_i) == "Sensor(ncx=576.0, nfx=576.0, dx=0.023, dy=0.023, width=576, height=384)"
    assert eval(repr(star_i), {"Sensor": Sensor}) == star_i
    assert (star_i.ncx, star_i.nfx, star_i.dx, star_i.dy, star_i.width, star_i.height) == (
        576.0, 576.0, 0.023, 0.023, 576, 384
    )
    assert star_i.dpx == 0.023 and star_i.nominal_centre() == (287.5, 191.5)


@pytest.mark.parametrize("protocol", range(pickle.HIGHEST_PROTOCOL + 1))
def test_pickle_round_trip_is_exact(willson_cam, star_i, protocol):
    c = willson_cam
    back = pickle.loads(pickle.dumps(c, protocol=protocol))
    assert isinstance(back, Camera) and back == c
    assert back.to_dict() == c.to_dict()
    plain = c.initial_camera
    assert pickle.loads(pickle.dumps(plain, protocol=protocol)) == plain
    assert pickle.loads(pickle.dumps(star_i, protocol=protocol)) == star_i
    assert copy.deepcopy(c) == c and copy.copy(c) == c


def test_immutable(willson_cam, star_i):
    with pytest.raises(AttributeError):
        willson_cam.f = 1.0
    with pytest.raises(AttributeError):
        star_i.dx = 1.0


# --- accepted input forms --------------------------------------------------------------


def test_list_and_fortran_input(ncc, star_i, willson_cam):
    world, image = ncc
    from_lists = calibrate_tsai(world.tolist(), image.tolist(), star_i, centre=list(WILLSON_CENTRE))
    assert from_lists == willson_cam
    fw, fi = np.asfortranarray(world), np.asfortranarray(image)
    assert fw.flags.f_contiguous and not fw.flags.c_contiguous
    assert calibrate_tsai(fw, fi, star_i, centre=np.array(WILLSON_CENTRE)) == willson_cam
    # Non-contiguous views, reversed views, other byte orders and integer dtypes.
    padded = np.zeros((300, 6))
    padded[:, ::2] = world
    assert calibrate_tsai(padded[:, ::2], image, star_i, centre=WILLSON_CENTRE) == willson_cam
    rev = calibrate_tsai(world[::-1], image[::-1], star_i, centre=WILLSON_CENTRE)
    assert math.isclose(rev.f, willson_cam.f, rel_tol=1e-9)
    big_endian = calibrate_tsai(world.astype(">f8"), image.astype(">f8"), star_i, centre=WILLSON_CENTRE)
    assert big_endian == willson_cam
    np.testing.assert_array_equal(willson_cam.project(fw), willson_cam.project(world))
    np.testing.assert_array_equal(willson_cam.project(world.tolist()), willson_cam.project(world))
    ints = np.array([[10, 10, 0], [30, 50, 20]])
    np.testing.assert_array_equal(willson_cam.project(ints), willson_cam.project(ints.astype(float)))


# --- errors ----------------------------------------------------------------------------


def spread_subset(world, image, n):
    """n points spread over the target (neither collinear nor coplanar)."""
    idx = np.linspace(0, len(world) - 1, n).astype(int) + np.arange(n) % 7
    idx = np.minimum(idx, len(world) - 1)
    return world[idx], image[idx]


@pytest.mark.parametrize(
    "world_shape, image_shape, match",
    [
        ((300, 2), (300, 2), r"world_points must have shape \(N, 3\) or \(N, 1, 3\); got shape \(300, 2\) \(reshape to \(N, 3\)"),
        ((300, 3), (300, 3), r"image_points must have shape \(N, 2\) or \(N, 1, 2\); got shape \(300, 3\) \(reshape to \(N, 2\)"),
        ((900,), (300, 2), r"world_points must have shape \(N, 3\) or \(N, 1, 3\); got shape \(900,\)"),
        ((3,), (2,), r"world_points must have shape \(N, 3\) or \(N, 1, 3\); got shape \(3,\)"),
        ((300, 3, 1), (300, 2), r"world_points must have shape \(N, 3\) or \(N, 1, 3\); got shape \(300, 3, 1\) \(reshape to \(N, 3\)"),
    ],
)
def test_wrong_shapes(ncc, star_i, world_shape, image_shape, match):
    world = np.ones(world_shape)
    image = np.ones(image_shape)
    with pytest.raises(ValueError, match=match):
        calibrate_tsai(world, image, star_i)


def test_length_mismatch(ncc, star_i):
    world, image = ncc
    with pytest.raises(ValueError, match="world_points has 300 points but image_points has 299"):
        calibrate_tsai(world, image[:-1], star_i)


@pytest.mark.parametrize("which", ["world_points", "image_points"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite(ncc, star_i, which, bad):
    world, image = (a.copy() for a in ncc)
    (world if which == "world_points" else image)[17, 1] = bad
    with pytest.raises(ValueError, match=rf"{which}\[17\] has a non-finite coordinate"):
        calibrate_tsai(world, image, star_i)


@pytest.mark.parametrize(
    "value, match",
    [
        ([["a", "b", "c"]], r"world_points must hold real numbers .*dtype <U1"),
        (np.ones((9, 3), dtype=complex), r"world_points must hold real numbers .*complex128"),
        (np.ones((9, 3), dtype=bool), r"world_points must hold real numbers .*bool"),
        ([[1.0, 2.0, 3.0], [1.0, 2.0]], r"world_points cannot be read as an array of numbers"),
        ([[1.0, None, 3.0]], r"world_points must hold real numbers .*dtype object"),
        (None, r"world_points must hold real numbers .*dtype object"),
    ],
)
def test_bad_dtypes(ncc, star_i, value, match):
    _, image = ncc
    with pytest.raises(ValueError, match=match):
        calibrate_tsai(value, image, star_i)


def test_too_few_points(ncc, star_i):
    world, image = spread_subset(ncc[0], ncc[1], 6)
    with pytest.raises(ValueError, match="6 points are too few for the non-coplanar variant"):
        calibrate_tsai(world, image, star_i)
    with pytest.raises(ValueError, match="too few"):
        calibrate_tsai(world[:2], image[:2], star_i)
    with pytest.raises(ValueError, match="too few"):
        calibrate_tsai(np.zeros((0, 3)), np.zeros((0, 2)), star_i)


def test_unknown_fix_name(ncc, star_i):
    world, image = ncc
    with pytest.raises(ValueError, match=r"unknown parameter \"focal\" in fix; the parameters are rotation, tx"):
        calibrate_tsai(world, image, star_i, fix=["cx", "focal"])
    with pytest.raises(ValueError, match=r"unknown parameter \"k1\""):
        calibrate_tsai(world, image, star_i, fix={"k1": 0.0})
    with pytest.raises(ValueError, match="parameter names must be strings"):
        calibrate_tsai(world, image, star_i, fix=[1, 2])
    with pytest.raises(ValueError, match="fix must be None, a list of parameter names or a dict"):
        calibrate_tsai(world, image, star_i, fix=3.5)
    with pytest.raises(ValueError, match=r"fix\[\"f\"\] must be a number"):
        calibrate_tsai(world, image, star_i, fix={"f": "seventy"})
    with pytest.raises(ValueError, match=r"fix\[\"rotation\"\] must be a \(3, 3\) rotation matrix or a rotation vector"):
        calibrate_tsai(world, image, star_i, fix={"rotation": np.eye(2)})
    with pytest.raises(ValueError, match="invalid option `rotation`: not a rotation matrix"):
        calibrate_tsai(world, image, star_i, fix={"rotation": 2 * np.eye(3)})
    with pytest.raises(ValueError, match="invalid option `f`: must be positive"):
        calibrate_tsai(world, image, star_i, fix={"f": -70.0})


def test_variant_mismatch(ncc, cc, star_i):
    with pytest.raises(ValueError, match="the points are coplanar .* use the coplanar variant"):
        calibrate_tsai(cc[0], cc[1], star_i, coplanar=False)
    with pytest.raises(ValueError, match="the points are not coplanar .* use the non-coplanar variant"):
        calibrate_tsai(ncc[0], ncc[1], star_i, coplanar=True)


def test_collinear_points(ncc, star_i):
    _, image = ncc
    t = np.linspace(0.0, 200.0, 20)
    line = np.c_[t, 0.5 * t + 3.0, 0.25 * t]
    with pytest.raises(ValueError, match="the points are collinear"):
        calibrate_tsai(line, image[:20], star_i)


def test_bad_options(ncc, star_i):
    world, image = ncc
    cases = [
        (dict(robust="huber"), "robust must be None or a pair"),
        (dict(robust=("huber",)), "robust must be None or a pair"),
        (dict(robust=("tukey", 1.0)), r"unknown robust loss \"tukey\""),
        (dict(robust=("huber", -1.0)), "robust scale_px is -1"),
        (dict(robust=("huber", float("nan"))), "robust scale_px is NaN"),
        (dict(reject_px=2.0), "reject_px needs a robust loss"),
        (dict(robust=("huber", 1.0), reject_px=0.0), "reject_px is 0"),
        (dict(max_iterations=0), "max_iterations is 0"),
        (dict(max_iterations=-5), "max_iterations is -5"),
        (dict(centre=(1.0, 2.0, 3.0)), r"centre must have shape \(2,\)"),
        (dict(centre=(np.nan, 2.0)), "centre has a non-finite entry"),
        (dict(centre=(258, 204), fix={"cx": 260.0}), "centre gives cx = 258 but fix holds cx = 260"),
    ]
    for kwargs, match in cases:
        with pytest.raises(ValueError, match=match):
            calibrate_tsai(world, image, star_i, **kwargs)
    with pytest.raises(ValueError, match="no convergence after 1 iterations"):
        calibrate_tsai(world, image, star_i, max_iterations=1)
    with pytest.raises(TypeError):
        calibrate_tsai(world, image, {"ncx": 576})
    with pytest.raises(TypeError):
        calibrate_tsai(world, image, star_i, True)  # keyword-only options


def test_project_errors(willson_cam):
    c = willson_cam
    behind = np.array([[10.0, 10.0, 0.0], [20.0, 20.0, 0.0], c.centre_in_world - 500.0 * c.rotation[2]])
    with pytest.raises(ValueError, match=r"world_points\[2\] cannot be projected: point is behind the camera"):
        c.project(behind)
    with pytest.raises(ValueError, match=r"world_points cannot be projected: point is behind the camera"):
        c.project(behind[2])
    with pytest.raises(ValueError, match=r"world_points\[1\] has a non-finite coordinate"):
        c.project([[1.0, 2.0, 3.0], [np.nan, 0.0, 0.0]])
    with pytest.raises(ValueError, match=r"world_points must have shape \(N, 3\), \(N, 1, 3\) or \(3,\); got shape \(2, 2\)"):
        c.project(np.zeros((2, 2)))
    with pytest.raises(ValueError, match=r"pixels must have shape \(N, 2\), \(N, 1, 2\) or \(2,\)"):
        c.undistort(np.zeros((4, 3)))
    with pytest.raises(ValueError, match=r"pixels\[0\] has a non-finite"):
        c.back_project([[np.inf, 1.0]])
    # Far outside the lens model's field (barrel distortion folds back).
    far = c.centre_in_world + 2000.0 * c.rotation[2] + 5000.0 * c.rotation[0]
    with pytest.raises(ValueError, match=r"world_points cannot be projected: ideal image radius"):
        c.project(far)


def test_constructor_errors(star_i, willson_cam):
    w = willson_cam
    args = [star_i, w.f, w.kappa1, w.cx, w.cy, w.sx, w.rotation, w.translation]

    def with_(i, v):
        a = list(args)
        a[i] = v
        return a

    for i, v, match in [
        (1, -1.0, "camera parameter `f` is invalid: must be positive"),
        (1, float("nan"), "camera parameter `f` is invalid: not finite"),
        (5, 0.0, "camera parameter `sx` is invalid: must be positive"),
        (6, 2 * np.eye(3), "camera parameter `rotation` is invalid: not a rotation matrix"),
        (6, np.diag([1.0, 1.0, -1.0]), "not a rotation matrix"),
        (6, np.eye(4), r"rotation must be a \(3, 3\) rotation matrix or a rotation vector \(OpenCV's rvec\) of shape \(3,\), \(3, 1\) or \(1, 3\); got shape \(4, 4\)"),
        (7, [1.0, 2.0], r"translation must have shape \(3,\), \(3, 1\) or \(1, 3\); got shape \(2,\)"),
        (7, [1.0, np.nan, 2.0], "translation has a non-finite entry"),
    ]:
        with pytest.raises(ValueError, match=match):
            Camera(*with_(i, v))
    with pytest.raises(ValueError, match="sensor constant `dx` is 0"):
        Sensor(576, 576, 0.0, 0.023, 576, 384)
    with pytest.raises(ValueError, match="sensor constant `ncx` is NaN"):
        Sensor(float("nan"), 576, 0.023, 0.023, 576, 384)
    with pytest.raises(ValueError, match="sensor constant `width` is -1; it must be a positive integer"):
        Sensor(576, 576, 0.023, 0.023, -1, 384)
    with pytest.raises(ValueError, match="sensor constant `height` is 0"):
        Sensor(576, 576, 0.023, 0.023, 576, 0)


def test_from_dict_errors(willson_cam, star_i):
    d = willson_cam.to_dict()
    bad = dict(d, focal=1.0)
    with pytest.raises(ValueError, match="invalid camera dict: unknown field `focal`"):
        Camera.from_dict(bad)
    missing = {k: v for k, v in d.items() if k != "f_mm"}
    with pytest.raises(ValueError, match="missing field `f_mm`"):
        Camera.from_dict(missing)
    rot = json.loads(json.dumps(d))
    rot["rotation_world_to_camera"][0][0] = 2.0
    with pytest.raises(ValueError, match="rotation"):
        Camera.from_dict(rot)
    cal = json.loads(json.dumps(d))
    del cal["calibration"]["covariance"]
    with pytest.raises(ValueError, match=r"camera dict\['calibration'\] has no key 'covariance'"):
        Camera.from_dict(cal)
    cal = json.loads(json.dumps(d))
    cal["calibration"]["extra"] = 1
    with pytest.raises(ValueError, match=r"unknown key 'extra'"):
        Camera.from_dict(cal)
    cal = json.loads(json.dumps(d))
    cal["calibration"]["variant"] = "planar"
    with pytest.raises(ValueError, match="calibration variant must be"):
        Camera.from_dict(cal)
    with pytest.raises(ValueError, match="needs a dict"):
        Camera.from_dict([1, 2, 3])
    with pytest.raises(ValueError, match="invalid sensor dict: unknown field `pitch`"):
        Sensor.from_dict(dict(star_i.to_dict(), pitch=1.0))
    with pytest.raises(ValueError, match="invalid sensor dict: sensor constant `dx` is -1"):
        Sensor.from_dict(dict(star_i.to_dict(), dx=-1.0))


# --- runtime behaviour -----------------------------------------------------------------


def progress_of_other_thread(call, attempts=5):
    """How far another Python thread gets while `call()` runs.

    With a huge switch interval the interpreter never forces the calling thread to hand over
    the GIL, and the spinning thread drops it at every step (time.sleep(0)); so the spinner
    advances only while `call` has released the GIL, and a call holding it gives exactly 0.
    """
    counter = [0]
    stop = threading.Event()
    started = threading.Event()

    def spin():
        started.set()
        while not stop.is_set():
            counter[0] += 1
            time.sleep(0)

    old = sys.getswitchinterval()
    sys.setswitchinterval(1000.0)
    t = threading.Thread(target=spin)
    t.start()
    started.wait()
    best = 0
    try:
        for _ in range(attempts):
            before = counter[0]
            call()
            best = max(best, counter[0] - before)
            if best > 0:
                break
    finally:
        stop.set()
        sys.setswitchinterval(old)
        t.join()
    return best


def test_long_calls_release_the_gil(ncc, star_i, willson_cam):
    world, image = ncc
    big = np.tile(world, (4000, 1))  # 1.2 million points
    assert progress_of_other_thread(lambda: willson_cam.project(big)) > 0
    assert progress_of_other_thread(lambda: willson_cam.back_project(willson_cam.project(big[:200000]))) > 0
    many_w, many_i = np.tile(world, (30, 1)), np.tile(image, (30, 1))
    assert progress_of_other_thread(lambda: calibrate_tsai(many_w, many_i, star_i)) > 0
    # The probe itself is sound: a short call that keeps the GIL lets nothing run.
    assert progress_of_other_thread(lambda: [willson_cam.to_dict() for _ in range(50)], attempts=1) == 0


def test_calibrations_in_threads_agree(ncc, star_i, willson_cam):
    from concurrent.futures import ThreadPoolExecutor

    world, image = ncc
    with ThreadPoolExecutor(4) as pool:
        cams = list(pool.map(lambda _: calibrate_tsai(world, image, star_i, centre=WILLSON_CENTRE), range(8)))
    assert all(c == willson_cam for c in cams)


@pytest.mark.parametrize("detached", [False, True])
def test_rust_panic_is_an_exception(detached, ncc, star_i):
    from gyrocal import _gyrocal

    with pytest.raises(BaseException, match="gyrocal test panic") as info:
        _gyrocal._panic_for_test(detached)
    assert type(info.value).__name__ == "PanicException"
    # The interpreter and the module still work.
    assert calibrate_tsai(ncc[0], ncc[1], star_i).variant == "non-coplanar"


def test_docstrings_everywhere():
    for name in gyrocal.__all__:
        obj = getattr(gyrocal, name)
        if callable(obj):
            assert obj.__doc__ and obj.__doc__.strip(), name
        if isinstance(obj, type):
            for attr, member in vars(obj).items():
                if attr.startswith("_"):
                    continue
                assert member.__doc__ and member.__doc__.strip(), f"{name}.{attr}"
    assert gyrocal.__doc__ and gyrocal._gyrocal.__doc__
    assert isinstance(gyrocal.__version__, str)
