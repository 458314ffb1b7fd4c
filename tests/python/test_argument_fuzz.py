"""Fuzzing the argument validation of every public entry point of the gyrocal package with
hypothesis.

Each test draws the arguments of one entry point from a mix of valid values and wrong ones:
wrong shapes, dtypes (bool, complex, object, strings, datetimes), non-contiguous, Fortran,
big-endian and zero-size arrays, NaN and infinities, huge, tiny and negative numbers, None,
nested and ragged lists, unknown keywords, and (for files) corrupted recordings and rig files.
The property, whatever the input:

- the call returns a valid result (finite numbers where the contract says so, the documented
  shapes), or raises an ordinary Exception (ValueError, TypeError, OverflowError,
  FileNotFoundError, FileExistsError) whose message names the offending argument (or dict
  key) whenever an argument is malformed;
- a Rust panic never crosses into Python (pyo3's PanicException is a BaseException, which
  `attempt` turns into a failure), and nothing crashes the interpreter;
- malformed input is never accepted silently: when an argument is malformed the call must
  raise.

What counts as well-formed mirrors the bindings' documented contract: an array argument is
whatever `numpy.asarray` turns into a real (float, signed or unsigned integer; not bool)
array of the documented shape, finite unless the docs say NaN is allowed; a number argument
is an int, a float or a NumPy real scalar (not a bool, complex number or array), a count an
int or NumPy integer (not a bool).

Python 3.11+ is needed to check the argument's name on errors raised by pyo3's own argument
conversion (it names the argument in a note, `while processing 'width'`); on older Pythons
such TypeError/OverflowError are accepted without the name.
"""

import math
import operator
import os
import re
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import gyrocal
from test_gyro import simulate as simulate_gyro

# Sized so that the whole file runs in well under a minute on two cores; `database=None` keeps
# hypothesis from writing a .hypothesis directory into the checkout, and `derandomize` makes
# every run draw the same examples, so that a failure reproduces and a pass stays a pass.
# GYROCAL_FUZZ_EXAMPLES=N draws N examples per test instead of 60, for a longer search.
FUZZ = settings(
    max_examples=int(os.environ.get("GYROCAL_FUZZ_EXAMPLES", "60")),
    deadline=None,
    database=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much],
)
FEW = settings(FUZZ, max_examples=25)

ACCEPTED = (ValueError, TypeError, OverflowError, FileNotFoundError, FileExistsError)
DEG = math.pi / 180.0
SENSOR = gyrocal.Sensor(576, 576, 0.023, 0.023, 576, 384)
DATA = Path(__file__).parents[1] / "data" / "willson-tsai"


# ---------------------------------------------------------------------------------------------
# The property


def attempt(fn, *args, **kwargs):
    """`(result, None)` or `(None, error)` for an ordinary exception; a panic or any other
    BaseException fails the test."""
    try:
        return fn(*args, **kwargs), None
    except (KeyboardInterrupt, SystemExit):
        raise
    except Exception as e:  # noqa: BLE001 - the type is checked right here
        name = getattr(fn, "__qualname__", repr(fn))
        assert isinstance(e, ACCEPTED), f"{name} raised {type(e).__name__}: {e}"
        assert str(e).strip(), f"{name} raised {type(e).__name__} without a message"
        return None, e
    except BaseException as e:  # pyo3_runtime.PanicException derives from BaseException
        name = getattr(fn, "__qualname__", repr(fn))
        raise AssertionError(f"{name} let {type(e).__name__} cross into Python: {e}") from None


def error_text(e):
    return "\n".join([str(e), *getattr(e, "__notes__", ())])


def names_one_of(e, names):
    """Whether the error's message (or pyo3's note) names one of `names` as a whole word."""
    text = error_text(e)
    if any(re.search(rf"(?<![A-Za-z0-9_]){re.escape(n)}(?![A-Za-z0-9_])", text) for n in names):
        return True
    # Before Python 3.11 exceptions have no notes: pyo3's conversion errors cannot name it.
    return sys.version_info < (3, 11) and type(e) in (TypeError, OverflowError)


def check(fn, args, kwargs=None, *, bad=(), on_success=None, error_names=()):
    """Calls fn(*args, **kwargs) and checks the property.

    bad: names of the malformed arguments: the call must raise, naming one of them.
    error_names: names one of which any error must carry even when every argument is
    well-formed (a documented "naming the index" contract).
    on_success: checks the result of a call that returned.
    Returns (result, error).
    """
    kwargs = kwargs or {}
    result, err = attempt(fn, *args, **kwargs)
    name = getattr(fn, "__qualname__", repr(fn))
    if bad:
        assert err is not None, f"{name} accepted malformed {sorted(bad)}: returned {result!r}"[:2000]
        assert names_one_of(err, bad), f"{name}: error does not name {sorted(bad)}: {error_text(err)}"
    elif err is not None and error_names:
        assert names_one_of(err, error_names), (
            f"{name}: error does not name {sorted(error_names)}: {error_text(err)}"
        )
    if err is None and on_success is not None:
        on_success(result)
    return result, err


def finite(a, what):
    a = np.asarray(a, dtype=float)
    assert np.isfinite(a).all(), f"{what} has non-finite values for well-formed input: {a}"


# ---------------------------------------------------------------------------------------------
# What is well-formed


def real_array(x, shape_ok, finite_required=True, nan_ok=False):
    """Whether the bindings' contract accepts `x` as an array argument."""
    if x is None:
        return False
    try:
        a = np.asarray(x)
    except Exception:  # noqa: BLE001 - ragged lists and the like
        return False
    if a.dtype.kind not in "fiu" or not shape_ok(a.shape):
        return False
    if a.dtype.kind == "f":
        values = a.astype(float)
        if nan_ok:
            return not np.isinf(values).any()
        if finite_required:
            return bool(np.isfinite(values).all())
    return True


def number(x):
    """x as float when the bindings take it as a number (an int, a float, a NumPy real scalar
    or 0-d array; not a bool, complex number, string, None or array), else None."""
    if isinstance(x, (str, bytes, complex, bool, np.bool_, np.complexfloating)) or x is None:
        return None
    if isinstance(x, np.ndarray) and (x.ndim != 0 or x.dtype.kind not in "iuf"):
        return None
    try:
        return float(x)
    except Exception:  # noqa: BLE001
        return None


def finite_number(x, test=lambda v: True):
    v = number(x)
    return v is not None and math.isfinite(v) and test(v)


def index_value(x, lo=None, hi=None):
    """x as int when it converts with operator.index (as pyo3's integer extraction does) and lies
    within [lo, hi], else None."""
    if isinstance(x, (bool, np.bool_)) or (isinstance(x, np.ndarray) and x.ndim > 0):
        return None
    try:
        v = operator.index(x)
    except Exception:  # noqa: BLE001
        return None
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        return None
    return v


def shape_is(*patterns):
    """Shape predicate: each pattern a tuple of ints and "N" (any length)."""

    def ok(shape):
        return any(
            len(shape) == len(p) and all(q == "N" or q == s for q, s in zip(p, shape)) for p in patterns
        )

    return ok


# ---------------------------------------------------------------------------------------------
# Strategies

EDGE_FLOATS = [
    math.nan, math.inf, -math.inf, 1e308, -1e308, 1e300, 1e154, -1e154, 1e20, 1e-308, 5e-324,
    0.0, -0.0, -1.0, 1.0,
]

odd_dtypes = st.sampled_from(
    [np.bool_, np.complex128, np.complex64, "U3", "S2", "datetime64[s]", "timedelta64[ms]"]
)


class Deep(list):
    """A list nested 100000 deep (cheap to build in Python, fatal to a recursive reader), with
    a short repr so that hypothesis can report an example holding it."""

    def __repr__(self):
        return "Deep()"


def deep_list(depth=100_000):
    a = []
    for _ in range(depth):
        a = [a]
    return Deep([a])


DEEP = deep_list()

junk_scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.sampled_from(EDGE_FLOATS),
    st.floats(),
    st.complex_numbers(max_magnitude=1e10),
    st.text(max_size=6),
    st.binary(max_size=6),
    st.builds(object),
    st.sampled_from([np.float32(1.5), np.int8(-3), np.uint64(2**63), np.complex64(1j), np.bool_(True)]),
)

junk_containers = st.one_of(
    st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
    st.lists(st.integers(-5, 5), max_size=4),
    st.lists(st.one_of(st.none(), st.text(max_size=2), st.floats()), min_size=1, max_size=4),
    st.sampled_from(
        [[[1.0, 2.0], [3.0]], [[1.0, 2.0, 3.0], "abc"], (), [], set(), DEEP, [None] * 3, {"a": DEEP}]
    ),
    hnp.arrays(odd_dtypes, hnp.array_shapes(min_dims=0, max_dims=4, min_side=0, max_side=4)),
    st.lists(st.one_of(st.integers(), st.text(max_size=2)), min_size=1, max_size=6).map(
        lambda v: np.array(v, dtype=object)
    ),
    hnp.arrays(
        np.float64,
        hnp.array_shapes(min_dims=0, max_dims=5, min_side=0, max_side=5),
        elements=st.sampled_from(EDGE_FLOATS) | st.floats(-1e3, 1e3),
    ),
    hnp.arrays(np.int64, hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=4)),
)

junk = st.one_of(junk_scalars, junk_containers)


@st.composite
def relayout(draw, a):
    """The same numbers as `a` in another layout: Fortran order, a strided or reversed view, a
    big-endian copy, a read-only copy, a list, or integers when the values are integral."""
    a = np.asarray(a, dtype=float)
    kinds = ["c", "f", "big-endian", "readonly", "list", "reversed"]
    if a.ndim >= 1 and a.shape[0] > 0:
        kinds.append("strided")
    if np.all(a == np.round(a)) and np.all(np.abs(a) < 2**52):
        kinds.append("int")
    kind = draw(st.sampled_from(kinds))
    if kind == "f":
        return np.asfortranarray(a)
    if kind == "big-endian":
        return a.astype(">f8")
    if kind == "readonly":
        b = a.copy()
        b.flags.writeable = False
        return b
    if kind == "list":
        return a.tolist()
    if kind == "reversed":
        return a[(slice(None, None, -1),) * a.ndim].copy()[(slice(None, None, -1),) * a.ndim]
    if kind == "strided":
        b = np.repeat(a, 2, axis=0)[::2]
        assert not b.flags.c_contiguous or a.shape[0] <= 1 or b.size == 0
        return b
    if kind == "int":
        return a.astype(np.int64)
    return np.ascontiguousarray(a)


def array_arg(valid, shape_ok, finite_required=True, nan_ok=False):
    """(value, well-formed) for an array argument: a valid array in any layout, the valid array
    with a NaN or infinity, cast to a wrong dtype, a random array of any shape, or junk."""

    def classify(x):
        return x, real_array(x, shape_ok, finite_required, nan_ok)

    @st.composite
    def poisoned(draw):
        a = np.array(draw(valid), dtype=float)
        if a.size == 0:
            return a, real_array(a, shape_ok, finite_required, nan_ok)
        i = draw(st.integers(0, a.size - 1))
        a.reshape(-1)[i] = draw(st.sampled_from([math.nan, math.inf, -math.inf]))
        return a, real_array(a, shape_ok, finite_required, nan_ok)

    @st.composite
    def wrong_dtype(draw):
        a = np.asarray(draw(valid))
        dtype = draw(st.sampled_from([np.bool_, np.complex128, object, "U8"]))
        try:
            return a.astype(dtype), False
        except (TypeError, ValueError):
            return None, False

    return st.one_of(
        valid.map(lambda a: (a, real_array(a, shape_ok, finite_required, nan_ok))),
        valid.flatmap(relayout).map(classify),
        poisoned(),
        wrong_dtype(),
        junk.map(classify),
    )


def scalar_arg(valid, ok):
    """(value, well-formed) for a number argument: valid values, edge values or junk."""
    return st.one_of(
        valid.map(lambda v: (v, ok(v))),
        st.sampled_from(EDGE_FLOATS).map(lambda v: (v, ok(v))),
        junk_scalars.map(lambda v: (v, ok(v))),
    )


def draw_args(data, spec):
    """Draws {name: (value, ok)}; each argument valid with probability about 3/4, so that most
    examples have one or two malformed arguments."""
    out = {}
    for name, (valid, wrong) in spec.items():
        if data.draw(st.integers(0, 3), label=f"{name} wrong?") == 0:
            out[name] = data.draw(wrong, label=name)
        else:
            out[name] = data.draw(valid, label=name)
    return out


def values(args):
    return {k: v for k, (v, _) in args.items()}


def malformed(args):
    return {k for k, (_, ok) in args.items() if not ok}


# ---------------------------------------------------------------------------------------------
# Fixtures: valid inputs to perturb


def look_at(centre, target=(0.0, 0.0, 0.0)):
    c = np.asarray(centre, float)
    z = np.asarray(target, float) - c
    z /= np.linalg.norm(z)
    x = np.cross([0.0, 0.0, -1.0], z)
    x /= np.linalg.norm(x)
    r = np.array([x, np.cross(z, x), z])
    return r, -r @ c


def camera(centre, f=16.0, kappa1=0.0):
    r, t = look_at(centre)
    return gyrocal.Camera(SENSOR, f, kappa1, 287.5, 191.5, 1.0, r, t)


CAMS = [camera((-700.0, -2000.0, 300.0)), camera((800.0, -2100.0, 200.0), kappa1=-2e-4)]


def spot_frame(yaw, pitch, roll, alpha=5 * DEG, beta=-5 * DEG):
    b = gyrocal.euler_to_matrix(yaw, pitch, roll)
    spots = []
    for angle, p0 in ((alpha, 50.0 * b.T @ [0, 0, 1]), (beta, np.zeros(3))):
        d = b.T @ [math.cos(angle), math.sin(angle), 0.0]
        for x in (-3500.0, 3500.0):
            spots.append(p0 + (x - p0[0]) / d[0] * d)
    return np.array(spots)


@pytest.fixture(scope="module")
def tsai_data():
    data = np.loadtxt(DATA / "ncc_cd.dat")
    return np.ascontiguousarray(data[:, :3]), np.ascontiguousarray(data[:, 3:])


@pytest.fixture(scope="module")
def calibrated(tsai_data):
    world, image = tsai_data
    image = image.copy()
    image[5] += 40.0  # an outlier, so that the robust stage records a rejection
    return gyrocal.calibrate_tsai(world, image, SENSOR, robust=("huber", 0.5))


@pytest.fixture(scope="module")
def gyro_data():
    return simulate_gyro(duration=2.0)


@pytest.fixture(scope="module")
def gyro_cal(gyro_data):
    t_att, euler, euler_cov, t_gyro, gyro = gyro_data
    return gyrocal.calibrate_gyro(t_att, euler, t_gyro, gyro, euler_cov=euler_cov)


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    d = tmp_path_factory.mktemp("fuzzsim")
    truth = gyrocal.simulate(
        d / "run.mcap", duration=0.2, rate=100.0, gyro="tactical", bin=8, frames_per_marker=0
    )
    return truth, d


floats_finite = st.floats(-1e6, 1e6, allow_nan=False)
angles = st.floats(-3.0, 3.0)


# ---------------------------------------------------------------------------------------------
# Sensor


def _sensor_ok(v):
    return finite_number(v, lambda x: x > 0)


def _pixels_ok(v):
    return index_value(v, 1, 2**32 - 1) is not None


SENSOR_SPEC = {
    "ncx": (st.sampled_from([576.0, 1024, 1.0]).map(lambda v: (v, True)), scalar_arg(floats_finite, _sensor_ok)),
    "nfx": (st.sampled_from([576.0, 1000, 1.0]).map(lambda v: (v, True)), scalar_arg(floats_finite, _sensor_ok)),
    "dx": (st.sampled_from([0.023, 0.0074, 1e-3]).map(lambda v: (v, True)), scalar_arg(floats_finite, _sensor_ok)),
    "dy": (st.sampled_from([0.023, 0.0074]).map(lambda v: (v, True)), scalar_arg(floats_finite, _sensor_ok)),
    "width": (st.sampled_from([576, 1, 4096]).map(lambda v: (v, True)), scalar_arg(st.integers(-5, 2**33), _pixels_ok)),
    "height": (st.sampled_from([384, 1]).map(lambda v: (v, True)), scalar_arg(st.integers(-5, 2**33), _pixels_ok)),
}


@FUZZ
@given(data=st.data())
def test_sensor_constructor(data):
    args = draw_args(data, SENSOR_SPEC)
    v = values(args)
    bad = malformed(args)
    if not bad:
        # The effective pixel pitch dx * ncx / nfx must be a positive finite number too.
        dpx = number(v["dx"]) * number(v["ncx"]) / number(v["nfx"])
        if not (math.isfinite(dpx) and dpx > 0):
            bad = {"ncx", "nfx", "dx", "dpx"}

    def ok(s):
        assert (s.ncx, s.nfx, s.dx, s.dy) == tuple(number(v[k]) for k in ("ncx", "nfx", "dx", "dy"))
        assert (s.width, s.height) == (operator.index(v["width"]), operator.index(v["height"]))
        finite([s.dpx, s.dpy], "Sensor pitch")
        assert gyrocal.Sensor.from_dict(s.to_dict()) == s

    check(gyrocal.Sensor, [v[k] for k in SENSOR_SPEC], bad=bad, on_success=ok)


HUGE_INT = 2**70


def mutate_dict(draw, d):
    """A deep copy of the nested dict `d` with one change: a value replaced by junk, a key
    deleted, or an unknown key added. Returns (new dict, key path, kind); kind is "huge" when
    the replacement is HUGE_INT, a number that a float entry may accept."""
    import copy

    d = copy.deepcopy(d)
    paths = []

    def walk(node, path):
        for k, v in node.items():
            paths.append(path + (k,))
            if isinstance(v, dict):
                walk(v, path + (k,))

    walk(d, ())
    path = draw(st.sampled_from(paths))
    parent = d
    for k in path[:-1]:
        parent = parent[k]
    kind = draw(st.sampled_from(["replace", "delete", "unknown"]))
    if kind == "replace":
        parent[path[-1]] = draw(
            st.sampled_from(
                ["not a number", object(), 1 + 2j, {"junk": 1}, DEEP, [None, None], b"\x00", HUGE_INT]
            )
        )
    elif kind == "delete":
        del parent[path[-1]]
    else:
        parent["zz_unknown"] = 1.0
        path = path[:-1] + ("zz_unknown",)
    if kind == "replace" and parent[path[-1]] is HUGE_INT:
        kind = "huge"
    return d, path, kind


@FUZZ
@given(data=st.data())
def test_sensor_from_dict(data):
    d, path, kind = mutate_dict(data.draw, SENSOR.to_dict())
    # HUGE_INT is out of range for every sensor entry (JSON integers are 64-bit).
    check(gyrocal.Sensor.from_dict, [d], bad={path[-1]})


@FUZZ
@given(value=junk)
def test_sensor_from_dict_needs_a_dict(value):
    if isinstance(value, dict):
        return
    check(gyrocal.Sensor.from_dict, [value], bad={"dict"})


# ---------------------------------------------------------------------------------------------
# Camera


rotations = st.tuples(angles, angles, angles).map(lambda a: gyrocal.rotation_from_euler(*a))


def is_rotation(x):
    """A (3, 3) rotation matrix, or an OpenCV rvec (3,), (3, 1), (1, 3) with a finite norm."""
    if real_array(x, shape_is((3,), (3, 1), (1, 3))):
        with np.errstate(over="ignore"):
            return bool(np.isfinite(np.linalg.norm(np.asarray(x, dtype=float))))
    if not real_array(x, shape_is((3, 3))):
        return False
    r = np.asarray(x, dtype=float)
    return np.abs(r @ r.T - np.eye(3)).max() <= 1e-9 and np.linalg.det(r) > 0


def camera_spec():
    pos = scalar_arg(st.floats(1e-3, 1e4), lambda v: finite_number(v, lambda x: x > 0))
    any_finite = scalar_arg(floats_finite, finite_number)
    return {
        "sensor": (st.just((SENSOR, True)), junk.map(lambda v: (v, False))),
        "f": (st.floats(1.0, 100.0).map(lambda v: (v, True)), pos),
        "kappa1": (st.floats(-1e-3, 1e-3).map(lambda v: (v, True)), any_finite),
        "cx": (st.floats(0.0, 576.0).map(lambda v: (v, True)), any_finite),
        "cy": (st.floats(0.0, 384.0).map(lambda v: (v, True)), any_finite),
        "sx": (st.floats(0.9, 1.1).map(lambda v: (v, True)), pos),
        "rotation": (
            rotations.map(lambda r: (r, True)),
            array_arg(rotations, shape_is((3, 3), (3,), (3, 1), (1, 3))).map(lambda a: (a[0], a[1] and is_rotation(a[0]))),
        ),
        "translation": (
            hnp.arrays(float, 3, elements=floats_finite).map(lambda t: (t, True)),
            array_arg(hnp.arrays(float, 3, elements=floats_finite), shape_is((3,), (3, 1), (1, 3))),
        ),
    }


CAMERA_SPEC = camera_spec()


@FUZZ
@given(data=st.data())
def test_camera_constructor(data):
    args = draw_args(data, CAMERA_SPEC)
    v = values(args)

    def ok(c):
        finite([c.f, c.kappa1, c.cx, c.cy, c.sx], "Camera parameters")
        finite(c.rotation, "Camera.rotation")
        finite(c.translation, "Camera.translation")
        assert gyrocal.Camera.from_dict(c.to_dict()) == c

    check(gyrocal.Camera, [v[k] for k in CAMERA_SPEC], bad=malformed(args), on_success=ok)


# Cameras from the reasonable to the absurd (huge focal lengths, distortion, scale factors).
fuzz_cameras = st.builds(
    lambda f, k, sx, rot, t: gyrocal.Camera(SENSOR, f, k, 287.5, 191.5, sx, rot, t),
    st.one_of(st.floats(1.0, 100.0), st.sampled_from([1e-300, 1e300, 1e-3, 1e8])),
    st.one_of(st.floats(-1e-3, 1e-3), st.sampled_from([-1e300, 1e300, -1.0, 1.0, 5e-324])),
    st.one_of(st.just(1.0), st.sampled_from([1e-300, 1e300])),
    rotations,
    st.one_of(
        st.just(np.array([0.0, 0.0, 2000.0])),
        hnp.arrays(float, 3, elements=st.sampled_from([0.0, 1e300, -1e300, 1e-300, 100.0])),
    ),
)

world_points = hnp.arrays(
    float,
    st.tuples(st.integers(0, 6), st.just(3)),
    elements=st.one_of(st.floats(-200.0, 200.0), st.sampled_from([1e300, -1e300, 1e-300, 0.0])),
)
pixel_points = hnp.arrays(
    float,
    st.tuples(st.integers(0, 6), st.just(2)),
    elements=st.one_of(st.floats(-1000.0, 1000.0), st.sampled_from([1e300, -1e300, 1e200, 1e-300])),
)


@FUZZ
@given(cam=fuzz_cameras, pts=array_arg(world_points, shape_is(("N", 3), ("N", 1, 3), (3,))))
def test_camera_project(cam, pts):
    value, ok = pts

    def valid(px):
        n = np.asarray(value).shape
        assert px.shape == ((2,) if len(n) == 1 else (n[0], 2))
        finite(px, "Camera.project")

    check(cam.project, [value], bad=set() if ok else {"world_points"}, on_success=valid, error_names={"world_points"})


@FUZZ
@given(cam=fuzz_cameras, pts=array_arg(pixel_points, shape_is(("N", 2), ("N", 1, 2), (2,))))
def test_camera_undistort_and_back_project(cam, pts):
    value, ok = pts
    n = None if not ok else np.asarray(value).shape

    def undistorted(u):
        assert u.shape == ((2,) if len(n) == 1 else (n[0], 2))
        finite(u, "Camera.undistort")

    def rays(r):
        origins, directions = r
        assert origins.shape == directions.shape == ((3,) if len(n) == 1 else (n[0], 3))
        finite(origins, "Camera.back_project origins")
        finite(directions, "Camera.back_project directions")
        np.testing.assert_allclose(np.linalg.norm(directions, axis=-1), 1.0, rtol=1e-12)

    bad = set() if ok else {"pixels"}
    check(cam.undistort, [value], bad=bad, on_success=undistorted, error_names={"pixels"})
    check(cam.back_project, [value], bad=bad, on_success=rays, error_names={"pixels"})


@FUZZ
@given(cam=st.sampled_from(CAMS), pts=hnp.arrays(float, (5, 3), elements=st.floats(-100.0, 100.0)), data=st.data())
def test_camera_methods_read_every_layout(cam, pts, data):
    ref = cam.project(pts)
    np.testing.assert_array_equal(cam.project(data.draw(relayout(pts))), ref)
    np.testing.assert_array_equal(cam.undistort(data.draw(relayout(ref))), cam.undistort(ref))


def opencv_spec():
    k_valid = st.builds(
        lambda fx, fy, cx, cy: np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]),
        st.floats(100.0, 5000.0), st.floats(100.0, 5000.0), st.floats(0.0, 576.0), st.floats(0.0, 384.0),
    )
    dist_valid = st.builds(
        lambda k1, k2, k3: np.array([k1, k2, 0.0, 0.0, k3]),
        st.floats(-0.3, 0.3), st.floats(-0.1, 0.1), st.floats(-0.01, 0.01),
    )

    def k_ok(x):
        if not real_array(x, shape_is((3, 3))):
            return False
        k = np.asarray(x, float)
        return k[0, 0] > 0 and k[1, 1] > 0 and k[0, 1] == 0 and np.array_equal(k[2], [0, 0, 1]) and k[1, 0] == 0

    return {
        "sensor": (st.just((SENSOR, True)), junk.map(lambda v: (v, False))),
        "camera_matrix": (k_valid.map(lambda k: (k, True)), array_arg(k_valid, shape_is((3, 3))).map(lambda a: (a[0], a[1] and k_ok(a[0])))),
        "dist_coeffs": (dist_valid.map(lambda d: (d, True)), array_arg(dist_valid, shape_is(("N",), (1, "N"), ("N", 1)))),
        "rotation": (
            st.one_of(st.none(), rotations).map(lambda r: (r, True)),
            array_arg(rotations, shape_is((3, 3), (3,), (3, 1), (1, 3))).map(lambda a: (a[0], a[1] and is_rotation(a[0]))),
        ),
        "translation": (
            st.just((None, True)),
            array_arg(hnp.arrays(float, 3, elements=floats_finite), shape_is((3,), (3, 1), (1, 3))),
        ),
    }


OPENCV_SPEC = opencv_spec()


@FUZZ
@given(data=st.data())
def test_camera_from_opencv(data):
    args = draw_args(data, OPENCV_SPEC)
    v = values(args)
    bad = malformed(args)
    # None is the documented default of rotation and translation.
    bad -= {k for k in ("rotation", "translation") if v[k] is None}

    def ok(r):
        cam, err = r
        finite([cam.f, cam.kappa1, cam.cx, cam.cy, cam.sx, err], "Camera.from_opencv")
        assert err >= 0

    check(gyrocal.Camera.from_opencv, [v[k] for k in OPENCV_SPEC], bad=bad, on_success=ok)


@FUZZ
@given(data=st.data())
def test_camera_from_dict(calibrated, data):
    d, path, kind = mutate_dict(data.draw, calibrated.to_dict())
    derived = path[-1] in ("std", "covariance_parameters") or (
        len(path) >= 2 and path[-2] in ("std",)
    )
    nullable = kind == "replace" and path[-1] in ("calibration", "rejection") and d_get(d, path) is None
    optional = kind == "delete" and path == ("calibration",)  # an uncalibrated camera
    bad = set() if derived or nullable or optional or kind == "huge" else {path[-1]}

    def ok(c):
        assert gyrocal.Camera.from_dict(c.to_dict()) == c

    check(gyrocal.Camera.from_dict, [d], bad=bad, on_success=ok, error_names={path[-1]})


def d_get(d, path):
    for k in path:
        d = d[k]
    return d


@FUZZ
@given(value=junk)
def test_camera_from_dict_needs_a_dict(value):
    if isinstance(value, dict):
        return
    check(gyrocal.Camera.from_dict, [value], bad={"dict"})


# ---------------------------------------------------------------------------------------------
# calibrate_tsai


def fix_arg():
    names = ["rotation", "tx", "ty", "tz", "f", "kappa1", "cx", "cy", "sx"]
    valid = st.one_of(
        st.none(),
        st.lists(st.sampled_from(names), max_size=3, unique=True),
        st.dictionaries(st.sampled_from(["cx", "cy", "kappa1"]), st.one_of(st.none(), st.floats(-1e-4, 300.0)), max_size=2),
    )
    wrong = st.one_of(
        st.sampled_from(["nonsense", ["f", "nonsense"], [1, 2], 42, object()]).map(lambda v: (v, False)),
        st.dictionaries(
            st.sampled_from(names + ["nonsense"]),
            st.one_of(junk_scalars, junk_containers),
            min_size=1,
            max_size=2,
        ).map(lambda d: (d, all(_fix_value_ok(k, v) for k, v in d.items()))),
    )
    return valid.map(lambda v: (v, True)), wrong


def _fix_value_ok(name, v):
    if name == "nonsense":
        return False
    if v is None:
        return True
    if name == "rotation":
        return is_rotation(v)
    return finite_number(v) and not isinstance(v, np.ndarray)


def tsai_spec(world, image):
    n = len(world)
    return {
        "world_points": (
            st.just((world, True)),
            array_arg(st.just(world), shape_is(("N", 3), ("N", 1, 3))).map(lambda a: (a[0], a[1] and np.shape(a[0])[0] == n)),
        ),
        "image_points": (
            st.just((image, True)),
            array_arg(st.just(image), shape_is(("N", 2), ("N", 1, 2))).map(lambda a: (a[0], a[1] and np.shape(a[0])[0] == n)),
        ),
        "sensor": (st.just((SENSOR, True)), junk.map(lambda v: (v, False))),
        "coplanar": (st.sampled_from([None, False]).map(lambda v: (v, True)), junk_scalars.map(lambda v: (v, v is None or isinstance(v, bool)))),
        "fix": fix_arg(),
        "centre": (
            st.sampled_from([None, (258.0, 204.0)]).map(lambda v: (v, True)),
            array_arg(st.just(np.array([258.0, 204.0])), shape_is((2,))),
        ),
        "robust": (
            st.sampled_from([None, ("huber", 1.0), ("cauchy", 0.5)]).map(lambda v: (v, True)),
            st.one_of(
                st.tuples(st.sampled_from(["huber", "cauchy", "l1", ""]), junk_scalars).map(
                    lambda r: (r, r[0] in ("huber", "cauchy") and finite_number(r[1], lambda x: x > 0) and not isinstance(r[1], np.ndarray))
                ),
                junk.map(lambda v: (v, v is None)),
            ),
        ),
        "reject_px": (st.just((None, True)), scalar_arg(st.floats(-1.0, 10.0), lambda v: v is None or finite_number(v, lambda x: x > 0))),
        "max_iterations": (
            st.sampled_from([200, 50]).map(lambda v: (v, True)),
            scalar_arg(st.integers(-(2**65), 2**65), lambda v: index_value(v, 1, 2**32 - 1) is not None),
        ),
        "recentre_origin": (st.just((True, True)), junk_scalars.map(lambda v: (v, isinstance(v, bool)))),
    }


@FEW
@given(data=st.data())
def test_calibrate_tsai(tsai_data, data):
    world, image = tsai_data
    args = draw_args(data, tsai_spec(world, image))
    v = values(args)
    bad = malformed(args)
    if v["reject_px"] is not None and v["robust"] is None:
        bad |= {"reject_px"}
    if not {"world_points", "image_points"} & bad:
        try:
            if len(np.asarray(v["world_points"])) != len(np.asarray(v["image_points"])):
                bad |= {"world_points", "image_points"}
        except Exception:  # noqa: BLE001
            pass

    def ok(cam):
        finite([cam.f, cam.kappa1, cam.cx, cam.cy, cam.sx, cam.rms_px, cam.sigma_px], "calibrate_tsai")
        finite(cam.rotation, "calibrate_tsai rotation")
        finite(cam.translation, "calibrate_tsai translation")
        assert cam.residuals.shape == (len(world), 2)

    kwargs = {k: v[k] for k in ("coplanar", "fix", "centre", "robust", "reject_px", "max_iterations", "recentre_origin")}
    check(gyrocal.calibrate_tsai, [v["world_points"], v["image_points"], v["sensor"]], kwargs, bad=bad, on_success=ok)


@FUZZ
@given(
    world=hnp.arrays(float, st.tuples(st.integers(0, 12), st.just(3)), elements=st.one_of(st.floats(-500, 500), st.sampled_from([1e300, -1e300, 1e-300]))),
    noise=st.floats(0.0, 1e3),
    scale=st.sampled_from([1.0, 1e-150, 1e150, 1e300]),
)
def test_calibrate_tsai_on_degenerate_points(world, noise, scale):
    """Well-formed but degenerate or absurd targets: a calibrated camera or the core's error."""
    with np.errstate(over="ignore"):  # huge targets overflow to inf: refused as non-finite
        world = world * scale
    image = np.random.default_rng(0).uniform(0, 500, (len(world), 2)) + noise

    def ok(cam):
        finite([cam.f, cam.kappa1, cam.cx, cam.cy, cam.sx, cam.rms_px], "calibrate_tsai")
        finite(cam.rotation, "calibrate_tsai rotation")

    check(gyrocal.calibrate_tsai, [world, image, SENSOR], on_success=ok)


# ---------------------------------------------------------------------------------------------
# rotation_from_euler, triangulate


@FUZZ
@given(data=st.data())
def test_rotation_from_euler(data):
    spec = {n: (angles.map(lambda v: (v, True)), scalar_arg(angles, finite_number)) for n in ("rx", "ry", "rz")}
    args = draw_args(data, spec)
    v = values(args)

    def ok(r):
        finite(r, "rotation_from_euler")
        assert is_rotation(r)

    check(gyrocal.rotation_from_euler, [v["rx"], v["ry"], v["rz"]], bad=malformed(args), on_success=ok)


def observed(points):
    return np.stack([c.project(points) for c in CAMS], axis=1)


spot_points = hnp.arrays(float, st.tuples(st.integers(0, 5), st.just(3)), elements=st.floats(-100.0, 100.0))
image_points_valid = spot_points.map(observed)


def triangulate_spec():
    plane_valid = st.sampled_from([None, (np.zeros(3), np.array([0.0, 0.0, 1.0]))])

    def plane_ok(p):
        if p is None:
            return True
        if isinstance(p, (str, bytes)) or not hasattr(p, "__len__"):
            return False
        try:
            point, normal = p
        except Exception:  # noqa: BLE001
            return False
        return (
            real_array(point, shape_is((3,)))
            and real_array(normal, shape_is((3,)))
            and np.linalg.norm(np.asarray(normal, float)) > 0
            and np.isfinite(np.linalg.norm(np.asarray(normal, float)))
        )

    return {
        "cameras": (
            st.just((CAMS, True)),
            st.one_of(
                junk.map(lambda v: (v, False)),
                st.sampled_from([[CAMS[0], "camera"], [CAMS[0], None], (c for c in CAMS)]).map(lambda v: (v, False)),
            ),
        ),
        "image_points": (
            image_points_valid.map(lambda a: (a, True)),
            array_arg(image_points_valid, shape_is(("N", 2, 2))),
        ),
        "method": (st.sampled_from(["optimal", "linear"]).map(lambda v: (v, True)), junk_scalars.map(lambda v: (v, False))),
        "return_cov": (st.booleans().map(lambda v: (v, True)), junk_scalars.map(lambda v: (v, isinstance(v, bool)))),
        "sigma_px": (st.floats(1e-3, 10.0).map(lambda v: (v, True)), scalar_arg(st.floats(-1.0, 1.0), lambda v: finite_number(v, lambda x: x > 0))),
        "plane": (
            plane_valid.map(lambda v: (v, True)),
            st.one_of(
                st.tuples(junk, junk).map(lambda p: (p, plane_ok(p))),
                st.tuples(st.just(np.zeros(3)), hnp.arrays(float, 3, elements=st.sampled_from([0.0, 1e-320, 1e300, math.nan, 1.0]))).map(lambda p: (p, plane_ok(p))),
                junk.map(lambda v: (v, plane_ok(v))),
            ),
        ),
    }


TRIANGULATE_SPEC = triangulate_spec()


@FUZZ
@given(data=st.data())
def test_triangulate(data):
    args = draw_args(data, TRIANGULATE_SPEC)
    v = values(args)
    bad = malformed(args)
    if v["method"] == "linear" and v["return_cov"] is True:
        bad |= {"return_cov"}

    def ok(r):
        n = np.asarray(v["image_points"]).shape[0]
        points, cov = r if v["return_cov"] is True else (r, None)
        assert points.shape == (n, 3)
        finite(points, "triangulate points")
        if cov is not None:
            assert cov.shape == (n, 3, 3)
            finite(cov, "triangulate covariance")

    kwargs = {k: v[k] for k in ("method", "return_cov", "sigma_px", "plane")}
    check(gyrocal.triangulate, [v["cameras"], v["image_points"]], kwargs, bad=bad, on_success=ok, error_names={"image_points"} if not bad and np.asarray(v["image_points"]).size else ())


# ---------------------------------------------------------------------------------------------
# Attitude: attitude, the Euler/matrix/quaternion conversions, the Attitude class

euler_rows = hnp.arrays(float, st.tuples(st.integers(0, 5), st.just(3)), elements=st.floats(-1.5, 1.5))
spot_frames = euler_rows.map(lambda e: np.array([spot_frame(*row) for row in e]).reshape(-1, 4, 3))


def attitude_spec():
    sigma_ok = lambda v: v is None or finite_number(v, lambda x: x > 0)  # noqa: E731
    return {
        "spots": (spot_frames.map(lambda s: (s, True)), array_arg(spot_frames, shape_is(("N", 4, 3)))),
        "alpha": (st.just((5 * DEG, True)), scalar_arg(angles, finite_number)),
        "beta": (st.just((-5 * DEG, True)), scalar_arg(angles, finite_number)),
        "method": (st.sampled_from(["optimal", "paper"]).map(lambda v: (v, True)), junk_scalars.map(lambda v: (v, False))),
        "sigma": (st.sampled_from([0.1, 1.0]).map(lambda v: (v, True)), scalar_arg(st.floats(-1.0, 1.0), sigma_ok)),
    }


ATTITUDE_SPEC = attitude_spec()


def attitude_ok(n):
    def ok(r):
        angles_, cov = r
        assert angles_.shape == (n, 3) and cov.shape == (n, 3, 3)
        finite(angles_, "attitude angles")
        # NaN covariance only at gimbal lock (documented).
        lock = np.abs(np.cos(angles_[:, 1])) < 1e-6
        finite(cov[~lock], "attitude covariance")

    return ok


@FUZZ
@given(data=st.data())
def test_attitude(data):
    args = draw_args(data, ATTITUDE_SPEC)
    v = values(args)
    bad = malformed(args)
    if v["sigma"] is None:
        bad |= {"sigma"}  # without spot_cov the covariance needs sigma
    n = np.shape(v["spots"])[0] if "spots" not in bad else 0
    kwargs = {"method": v["method"], "sigma": v["sigma"]}
    a, b = number(v["alpha"]), number(v["beta"])
    if "alpha" not in bad and "beta" not in bad and abs(math.sin(a - b)) < 1e-3:
        # (Nearly) parallel beams: the core may refuse them first, naming both angles.
        _, err = check(gyrocal.attitude, [v["spots"], v["alpha"], v["beta"]], kwargs, on_success=attitude_ok(n), error_names=bad | {"alpha", "beta"})
        assert err is not None or not bad, f"attitude accepted malformed {sorted(bad)}"
        return
    check(gyrocal.attitude, [v["spots"], v["alpha"], v["beta"]], kwargs, bad=bad, on_success=attitude_ok(n))


@FUZZ
@given(
    spots=spot_frames,
    cov=st.one_of(
        junk,
        hnp.arrays(float, st.tuples(st.integers(0, 3), st.just(4), st.just(3), st.just(3)), elements=st.sampled_from([0.0, 1.0, -1.0, 1e300, 1e-300, math.nan, math.inf])),
    ),
    data=st.data(),
)
def test_attitude_spot_cov(spots, cov, data):
    ok = real_array(cov, shape_is((len(spots), 4, 3, 3)))
    if data.draw(st.booleans()):
        # A valid covariance: random symmetric positive definite matrices.
        a = data.draw(hnp.arrays(float, (len(spots), 4, 3, 3), elements=st.floats(-1.0, 1.0)))
        cov = a @ np.swapaxes(a, -1, -2) + 1e-3 * np.eye(3)
        ok = True
    check(gyrocal.attitude, [spots, 5 * DEG, -5 * DEG], {"spot_cov": cov}, bad=set() if ok else {"spot_cov"}, on_success=attitude_ok(len(spots)))


@FUZZ
@given(
    spots=hnp.arrays(float, st.tuples(st.integers(1, 3), st.just(4), st.just(3)), elements=st.one_of(st.floats(-1e4, 1e4), st.sampled_from([0.0, 1e300, -1e300, 1e-300, 1e154]))),
    method=st.sampled_from(["optimal", "paper"]),
)
def test_attitude_of_arbitrary_spots(spots, method):
    """Well-formed spots that are not a rig's (coincident, huge, anywhere): finite attitudes or
    an error naming the frame."""
    check(gyrocal.attitude, [spots, 5 * DEG, -5 * DEG], {"method": method, "sigma": 0.1}, on_success=attitude_ok(len(spots)), error_names={"spots"})


angle_shapes = hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=4)


@st.composite
def euler_triplet(draw):
    """(yaw, pitch, roll, ok): three arrays of one shape, or something wrong in one of them."""
    shape = draw(angle_shapes)
    arrays = [draw(hnp.arrays(float, shape, elements=st.floats(-1e6, 1e6))) for _ in range(3)]
    out, bad = [], set()
    for name, a in zip(("yaw", "pitch", "roll"), arrays):
        if draw(st.integers(0, 3)) == 0:
            x = draw(st.one_of(junk, st.just(a).flatmap(relayout), hnp.arrays(float, angle_shapes, elements=st.floats(-3, 3))))
            if not real_array(x, lambda s: True):
                bad.add(name)
            out.append(x)
        else:
            out.append(draw(relayout(a)) if a.ndim else float(a))
    if not bad:
        # Any shape will do, as long as the arrays among the three agree (a scalar goes with
        # them).
        shapes = {np.shape(x) for x in out if np.ndim(x) > 0}
        if len(shapes) > 1:
            bad = {"yaw", "pitch", "roll"}
        shape = next(iter(shapes), ())
    return out, bad, shape


@FUZZ
@given(t=euler_triplet())
def test_euler_conversions(t):
    (yaw, pitch, roll), bad, shape = t
    names = bad | ({"yaw", "pitch", "roll"} if bad else set())
    for fn, tail in (
        (gyrocal.euler_to_matrix, (3, 3)),
        (gyrocal.euler_to_quaternion, (4,)),
        (gyrocal.euler_to_scipy_quat, (4,)),
    ):

        def ok(r, tail=tail):
            assert r.shape == tuple(shape) + tail
            finite(r, fn.__name__)

        check(fn, [yaw, pitch, roll], bad=names, on_success=ok)


@FUZZ
@given(m=array_arg(
    euler_rows.map(lambda e: gyrocal.euler_to_matrix(e[:, 0], e[:, 1], e[:, 2])),
    lambda s: len(s) >= 2 and s[-2:] == (3, 3),  # (3, 3) or (..., 3, 3)
))
def test_matrix_to_euler(m):
    value, ok = m

    def valid(r):
        finite(r, "matrix_to_euler")

    check(gyrocal.matrix_to_euler, [value], bad=set() if ok else {"m"}, on_success=valid, error_names={"m"})


@FUZZ
@given(q=array_arg(
    hnp.arrays(float, st.tuples(st.integers(0, 4), st.just(4)), elements=st.one_of(st.floats(-1.0, 1.0), st.sampled_from([0.0, 1e300, 1e-300, 5e-324]))),
    lambda s: len(s) >= 1 and s[-1] == 4,  # (4,) or (..., 4)
))
def test_quaternion_to_euler(q):
    value, ok = q

    def valid(r):
        finite(r, "quaternion_to_euler")

    check(gyrocal.quaternion_to_euler, [value], bad=set() if ok else {"q"}, on_success=valid, error_names={"q"})


try:
    from scipy.spatial.transform import Rotation
except ImportError:  # scipy is optional: its tests are skipped without it
    Rotation = None
needs_scipy = pytest.mark.skipif(Rotation is None, reason="scipy is not installed")


@needs_scipy
@FEW
@given(value=st.one_of(junk, euler_rows.filter(len).map(lambda e: Rotation.from_quat(gyrocal.euler_to_scipy_quat(e[:, 0], e[:, 1], e[:, 2])))))
def test_scipy_to_euler(value):
    ok = Rotation is not None and isinstance(value, Rotation)

    def valid(r):
        finite(r, "scipy_to_euler")

    check(gyrocal.scipy_to_euler, [value], bad=set() if ok else {"rotation"}, on_success=valid)
    check(gyrocal.Attitude.from_scipy, [value], bad=set() if ok else {"rotation"})


def attitude_class_spec():
    return {
        "euler": (euler_rows.map(lambda e: (e, True)), array_arg(euler_rows, shape_is(("N", 3), (3,)))),
        "cov": (
            st.just((None, True)),
            array_arg(
                hnp.arrays(float, st.tuples(st.integers(0, 5), st.just(3), st.just(3)), elements=st.floats(0, 1)),
                shape_is(("N", 3, 3), (3, 3)),
                nan_ok=True,
            ),
        ),
        "t": (st.just((None, True)), array_arg(hnp.arrays(float, st.integers(0, 5), elements=floats_finite), shape_is(("N",), ()))),
    }


ATTITUDE_CLASS_SPEC = attitude_class_spec()


@FUZZ
@given(data=st.data())
def test_attitude_class(data):
    args = draw_args(data, ATTITUDE_CLASS_SPEC)
    v = values(args)
    bad = malformed(args)
    if "euler" not in bad:
        es = np.shape(v["euler"])
        n = es[0] if len(es) == 2 else 1
        for key, want in (("cov", {(n, 3, 3)} | ({(3, 3)} if len(es) == 1 else set())), ("t", {(n,)} | ({()} if len(es) == 1 else set()))):
            if v[key] is not None and key not in bad and np.shape(v[key]) not in want:
                bad.add(key)
    for key in ("cov", "t"):
        if v[key] is None:
            bad.discard(key)

    def ok(a):
        finite(a.euler, "Attitude.euler")
        finite(a.matrix, "Attitude.matrix")
        finite(a.quaternion, "Attitude.quaternion")
        assert gyrocal.Attitude.from_dict(a.to_dict()) == a
        assert len(a) == a.euler.shape[0]

    check(gyrocal.Attitude, [v["euler"]], {"cov": v["cov"], "t": v["t"]}, bad=bad, on_success=ok)


@FUZZ
@given(data=st.data())
def test_attitude_from_dict(data):
    e = data.draw(euler_rows.filter(len))
    a = gyrocal.Attitude(e, np.broadcast_to(np.eye(3) * 1e-8, (len(e), 3, 3)), np.arange(len(e)) * 0.01)
    d, path, kind = mutate_dict(data.draw, a.to_dict())
    nullable = kind in ("replace", "delete") and path[-1] in ("cov", "t") and (kind == "delete" or d_get(d, path) is None)
    check(gyrocal.Attitude.from_dict, [d], bad=set() if nullable or kind == "huge" else {path[-1]}, error_names={path[-1]})
    check(gyrocal.Attitude.from_dict, [{1: 2, "euler": e}], bad={"dict", "keys"})


@pytest.fixture(scope="module")
def rec_arrays(recording):
    truth, _ = recording
    return gyrocal.read_recording(truth["recording"], rig=truth["rig"])


@FUZZ
@given(value=junk, key=st.sampled_from(["euler", "euler_cov", "t", None]))
def test_attitude_from_recording(rec_arrays, value, key):
    if key is None:
        check(gyrocal.Attitude.from_recording, [value], bad={"dict", "rec"})
        return
    rec = dict(rec_arrays)
    rec[key] = value
    n = len(rec_arrays["t"])
    want = {"euler": shape_is((n, 3)), "euler_cov": shape_is((n, 3, 3)), "t": shape_is((n,))}[key]
    # None leaves cov or t out, as for Attitude(rec["euler"], rec["euler_cov"], rec["t"]).
    ok = real_array(value, want, nan_ok=key == "euler_cov") or (value is None and key != "euler")
    check(gyrocal.Attitude.from_recording, [rec], bad=set() if ok else {key})


# ---------------------------------------------------------------------------------------------
# calibrate_gyro and GyroCalibration


def times_ok(x):
    if not real_array(x, shape_is(("N",))):
        return False
    t = np.asarray(x, float)
    return bool(np.all(np.diff(t) > 0))


def gyro_spec(t_att, euler, euler_cov, t_gyro, gyro):
    m, n = len(t_att), len(t_gyro)
    return {
        "t_att": (st.just((t_att, True)), array_arg(st.just(t_att), shape_is((m,))).map(lambda a: (a[0], a[1] and times_ok(a[0])))),
        "euler": (st.just((euler, True)), array_arg(st.just(euler), shape_is((m, 3)))),
        "t_gyro": (st.just((t_gyro, True)), array_arg(st.just(t_gyro), shape_is((n,))).map(lambda a: (a[0], a[1] and times_ok(a[0])))),
        "gyro": (st.just((gyro, True)), array_arg(st.just(gyro), shape_is((n, 3)))),
        # None is the documented "not given" (a dtype that cannot be cast also draws None).
        "euler_cov": (
            st.sampled_from([None, euler_cov]).map(lambda v: (v, True)),
            array_arg(st.just(euler_cov), shape_is((m, 3, 3))).map(lambda a: (a[0], a[1] or a[0] is None)),
        ),
        "gravity": (st.just((9.80665, True)), scalar_arg(st.floats(-10.0, 100.0), lambda v: finite_number(v, lambda x: x >= 0))),
        "terms": (
            st.sampled_from([None, ["K", "bias"], "bias", ("K", "bias", "G", "time_offset", "bias_rate")]).map(lambda v: (v, True)),
            st.one_of(
                st.sampled_from([[], "nonsense", ["K", 3], 42, ["k"]]).map(lambda v: (v, False)),
                junk.map(lambda v: (v, v is None)),
            ),
        ),
    }


def gyro_result_ok(cal):
    finite(cal.K, "K")
    finite(cal.bias, "bias")
    finite(cal.G, "G")
    finite([cal.time_offset, cal.residual_rms, cal.rate_noise_psd, cal.chi2], "fit statistics")
    finite(cal.covariance, "covariance")
    assert gyrocal.GyroCalibration.from_dict(cal.to_dict()) == cal


@FEW
@given(data=st.data())
def test_calibrate_gyro(gyro_data, data):
    args = draw_args(data, gyro_spec(*gyro_data))
    v = values(args)
    kwargs = {k: v[k] for k in ("euler_cov", "gravity", "terms")}
    check(gyrocal.calibrate_gyro, [v["t_att"], v["euler"], v["t_gyro"], v["gyro"]], kwargs, bad=malformed(args), on_success=gyro_result_ok)


@FEW
@given(
    scale=st.sampled_from([1e-300, 1e-150, 1e150, 1e300]),
    which=st.sampled_from(["gyro", "t_att", "t_gyro", "euler_cov", "gravity"]),
    cut=st.integers(0, 5),
)
def test_calibrate_gyro_on_absurd_data(gyro_data, scale, which, cut):
    """Well-formed but absurd streams (huge or tiny gyro output, times, covariances, gravity;
    a handful of samples): a finite calibration or the core's error."""
    t_att, euler, euler_cov, t_gyro, gyro = (np.array(a) for a in gyro_data)
    kwargs = {"euler_cov": euler_cov}
    if which == "gyro":
        gyro = gyro * scale
    elif which == "t_att":
        t_att = t_att * scale
    elif which == "t_gyro":
        t_gyro = t_gyro * scale
    elif which == "euler_cov":
        kwargs["euler_cov"] = euler_cov * scale
    else:
        kwargs["gravity"] = scale
    if cut:
        t_att, euler, kwargs["euler_cov"] = t_att[:cut], euler[:cut], kwargs["euler_cov"][:cut]
    check(gyrocal.calibrate_gyro, [t_att, euler, t_gyro, gyro], kwargs, on_success=gyro_result_ok)


@FUZZ
@given(data=st.data())
def test_gyro_calibration_from_dict(gyro_cal, data):
    d, path, kind = mutate_dict(data.draw, gyro_cal.to_dict())
    # Absent from dicts written before they existed.
    further = ("asymmetry", "nonlinearity_quadratic", "nonlinearity_cubic", "G2", "separation", "autocorrelation", "motion_range", "budget_std")
    optional = kind == "delete" and (
        (path[-1] in ("bias_rate", "bias_quadratic", "bias_epoch", "iterations", "coarse_time_offset", "attitude_variance", "rate_noise", "linearity", *further) and len(path) == 1)
        # The linearity check's parameters were not kept before; its failure is derived.
        or path in (("linearity", "least_determined_by"), ("linearity", "failure"))
    )
    # std and parameter_names are derived: only checked for presence (documented);
    # std_reference and std_total are derived from budget_std, absent without a budget.
    derived = (
        (path[0] in ("std", "parameter_names") and (len(path) > 1 or kind == "replace"))
        or (path[0] in ("std_reference", "std_total") and kind != "unknown")
        or (path == ("linearity", "failure") and kind != "unknown")
    )
    nullable = (
        kind == "replace"
        and path[-1] in ("coarse_time_offset", "attitude_variance", "bias_epoch", "separation", "autocorrelation", "motion_range")
        and d_get(d, path) is None
    )
    bad = set() if optional or derived or nullable or kind == "huge" else {path[-1]}

    def ok(c):
        assert gyrocal.GyroCalibration.from_dict(c.to_dict()) == c

    check(gyrocal.GyroCalibration.from_dict, [d], bad=bad, on_success=ok, error_names=set() if derived else {path[-1]})


@FUZZ
@given(value=junk)
def test_gyro_calibration_from_dict_needs_a_dict(value):
    if isinstance(value, dict):
        return
    check(gyrocal.GyroCalibration.from_dict, [value], bad={"dict"})


# ---------------------------------------------------------------------------------------------
# read_recording and simulate


paths_junk = st.one_of(junk_scalars.filter(lambda v: not isinstance(v, (str, bytes))), st.just(["a.mcap"]))


def read_spec(truth, d):
    gyro_topic = truth["gyro"]["topic"]
    log_ok = lambda v: v is None or (index_value(v, 0, 2**64 - 1) is not None and not isinstance(v, (bool, np.bool_)))  # noqa: E731
    return {
        "path": (
            st.sampled_from([truth["recording"], Path(truth["recording"])]).map(lambda v: (v, True)),
            st.one_of(paths_junk.map(lambda v: (v, False)), st.just((str(d / "missing.mcap"), False))),
        ),
        "rig": (
            st.sampled_from([None, truth["rig"]]).map(lambda v: (v, True)),
            st.one_of(paths_junk.map(lambda v: (v, v is None)), st.just((str(d / "missing.toml"), False))),
        ),
        "topics": (
            st.sampled_from([None, gyro_topic, [gyro_topic]]).map(lambda v: (v, True)),
            st.one_of(
                st.sampled_from(["/no/such/topic", [], [gyro_topic, 3], [None]]).map(lambda v: (v, False)),
                junk.map(lambda v: (v, v is None)),
            ),
        ),
        "start": (st.just((None, True)), junk_scalars.map(lambda v: (v, log_ok(v)))),
        "end": (st.just((None, True)), junk_scalars.map(lambda v: (v, log_ok(v)))),
        "cameras": (
            st.just((None, True)),
            st.one_of(junk.map(lambda v: (v, v is None)), st.just(([CAMS[0]], False)), st.just((truth["cameras"], True))),
        ),
        "epoch_ns": (st.just((None, True)), junk_scalars.map(lambda v: (v, v is None or index_value(v, -(2**63), 2**63 - 1) is not None))),
    }


@FEW
@given(data=st.data())
def test_read_recording(recording, data):
    truth, d = recording
    args = draw_args(data, read_spec(truth, d))
    v = values(args)
    bad = malformed(args)
    if v["cameras"] is not None and v["rig"] is None and "cameras" not in bad:
        bad |= {"cameras", "rig"}

    def ok(rec):
        n, m = len(rec["t"]), len(rec["gyro_t"])
        finite(rec["t"], "read_recording t")
        finite(rec["euler"], "read_recording euler")
        assert rec["euler"].shape == (n, 3) and rec["gyro"].shape == (m, 3)

    kwargs = {k: v[k] for k in ("cameras", "epoch_ns")}
    check(gyrocal.read_recording, [v["path"], v["rig"], v["topics"], v["start"], v["end"]], kwargs, bad=bad, on_success=ok)


@FEW
@given(data=st.data())
def test_read_recording_of_corrupted_files(recording, data, tmp_path_factory):
    """Truncated, bit-flipped and random files: arrays or an error naming the file."""
    truth, _ = recording
    original = Path(truth["recording"]).read_bytes()
    kind = data.draw(st.sampled_from(["truncate", "flip", "random", "splice"]))
    if kind == "truncate":
        blob = original[: data.draw(st.integers(0, len(original) - 1))]
    elif kind == "flip":
        blob = bytearray(original)
        for _ in range(data.draw(st.integers(1, 8))):
            i = data.draw(st.integers(0, len(blob) - 1))
            blob[i] ^= 1 << data.draw(st.integers(0, 7))
        blob = bytes(blob)
    elif kind == "random":
        blob = original[:8] + data.draw(st.binary(max_size=512))
    else:
        i = data.draw(st.integers(0, len(original) - 1))
        blob = original[:i] + data.draw(st.binary(min_size=1, max_size=64)) + original[i:]
    path = tmp_path_factory.mktemp("corrupt") / "bad.mcap"
    path.write_bytes(blob)
    rig = data.draw(st.sampled_from([None, truth["rig"]]))
    check(gyrocal.read_recording, [path], {"rig": rig}, error_names={str(path), "path", "rig", "topic", "camera"})


@FEW
@given(data=st.data())
def test_read_recording_with_corrupted_rig(recording, data, tmp_path_factory):
    """A rig file with one line changed: arrays or an error naming the rig file or field."""
    truth, _ = recording
    lines = Path(truth["rig"]).read_text().splitlines()
    i = data.draw(st.integers(0, len(lines) - 1))
    kind = data.draw(st.sampled_from(["number", "delete", "duplicate", "garbage"]))
    line = lines[i]
    if kind == "number" and re.search(r"-?\d+(\.\d+)?([eE][-+]?\d+)?", line):
        repl = data.draw(st.sampled_from(["nan", "inf", "-inf", "-1", "0", "1e308", "1e400", "99999999999999999999", "\"x\"", "[]", "-0.0", "1e-320"]))
        line = re.sub(r"-?\d+(\.\d+)?([eE][-+]?\d+)?", repl, line, count=1)
        lines[i] = line
    elif kind == "delete":
        del lines[i]
    elif kind == "duplicate":
        lines.insert(i, line)
    else:
        lines[i] = data.draw(st.text(max_size=20))
    rig = tmp_path_factory.mktemp("rig") / "rig.toml"
    rig.write_text("\n".join(lines) + "\n")
    # The calibration files the rig names are resolved relative to it: copy them beside it.
    for f in truth["camera_files"]:
        (rig.parent / Path(f).name).write_bytes(Path(f).read_bytes())

    def ok(rec):
        finite(rec["t"], "read_recording t")
        finite(rec["euler"], "read_recording euler")

    check(gyrocal.read_recording, [truth["recording"]], {"rig": rig}, on_success=ok, error_names={str(rig), "rig", str(truth["recording"])})


def simulate_spec(tmp):
    pos = lambda v: finite_number(v, lambda x: x > 0)  # noqa: E731
    flag = lambda v: (v, isinstance(v, (bool, np.bool_)))  # noqa: E731
    return {
        "duration": (st.sampled_from([0.02, 0.05]).map(lambda v: (v, True)), scalar_arg(st.floats(-1.0, 0.0) | st.sampled_from([1e9, 1e12]), pos)),
        "rate": (st.sampled_from([100.0, 50]).map(lambda v: (v, True)), scalar_arg(st.floats(-10.0, 0.0) | st.sampled_from([1e9, 1e15]), pos)),
        "seed": (st.integers(0, 2**64 - 1).map(lambda v: (v, True)), junk_scalars.map(lambda v: (v, index_value(v, 0, 2**64 - 1) is not None))),
        "gyro": (st.sampled_from([None, "tactical", "consumer", "navigation"]).map(lambda v: (v, True)), junk_scalars.map(lambda v: (v, v is None))),
        "gyro_rate": (st.just((None, True)), scalar_arg(st.floats(-10.0, 0.0) | st.sampled_from([1e9, 1e15, 400.0]), lambda v: v is None or pos(v))),
        "gyro_clock_offset": (st.just((None, True)), scalar_arg(st.floats(-1.0, 1.0), lambda v: v is None or finite_number(v))),
        "bin": (st.just((8, True)), junk_scalars.map(lambda v: (v, index_value(v, 1, 2**32 - 1) is not None))),
        "rig": (st.just((None, True)), st.one_of(paths_junk.map(lambda v: (v, v is None)), st.just((str(tmp / "missing.toml"), False)))),
        "noise": (st.booleans().map(lambda v: (v, True)), junk_scalars.map(flag)),
        "frames_per_marker": (st.just((0, True)), junk_scalars.map(lambda v: (v, index_value(v, 0, 2**32 - 1) is not None))),
        "overwrite": (st.just((True, True)), junk_scalars.map(flag)),
    }


@FEW
@given(data=st.data())
def test_simulate(tmp_path_factory, data):
    tmp = tmp_path_factory.mktemp("fuzzsimulate")
    args = draw_args(data, simulate_spec(tmp))
    v = values(args)
    bad = malformed(args)
    if v["gyro"] is None and (v["gyro_rate"] is not None or v["gyro_clock_offset"] is not None):
        bad |= {"gyro_rate", "gyro_clock_offset", "gyro"}
    if not bad:
        # Well-formed sizes beyond the simulator's limits must be refused, naming the option;
        # plausible ones too slow for this test are skipped (a valid call, not a fuzz case).
        frames = number(v["duration"]) * number(v["rate"])
        fpm, bin_ = operator.index(v["frames_per_marker"]), operator.index(v["bin"])
        gyro_rate = number(v["gyro_rate"]) if v["gyro_rate"] is not None else 400.0
        samples = number(v["duration"]) * gyro_rate if v["gyro"] is not None else 0.0
        if frames > 1e8:
            bad = {"duration", "rate", "duration_s", "rate_hz"}
        elif v["gyro"] is not None and gyro_rate > 1e6:
            bad = {"gyro_rate", "rate_hz"}
        elif samples > 1e9:
            bad = {"gyro_rate", "duration", "rate_hz", "duration_s"}
        elif fpm >= 2**27:
            bad = {"frames_per_marker"}
        elif frames > 20 or samples > 1e4 or fpm > 0 or bin_ < 8:
            return
    path = data.draw(st.sampled_from([tmp / "sim.mcap", str(tmp / "sim.mcap")]))

    def ok(truth):
        finite(truth["euler"], "simulate euler")
        finite(truth["spots"], "simulate spots")
        assert Path(truth["recording"]).exists()

    kwargs = {k: v[k] for k in simulate_spec(tmp)}
    check(gyrocal.simulate, [path], kwargs, bad=bad, on_success=ok)


@FEW
@given(fpm=st.sampled_from([2**27, 2**31, 2**32 - 1]), duration=st.sampled_from([1e6, 1e9]), rate=st.sampled_from([1e3, 1e6]))
def test_simulate_refuses_absurd_sizes_quickly(tmp_path_factory, fpm, duration, rate):
    """Recordings that would take hours or fill the disk are refused up front, naming the
    option (no file is written)."""
    tmp = tmp_path_factory.mktemp("absurd")
    check(gyrocal.simulate, [tmp / "a.mcap"], {"frames_per_marker": fpm, "bin": 8}, bad={"frames_per_marker"})
    check(gyrocal.simulate, [tmp / "b.mcap"], {"duration": duration, "rate": rate, "bin": 8}, bad={"duration", "rate", "duration_s", "rate_hz"})
    assert not any(tmp.iterdir())


def test_simulate_names_an_existing_file(tmp_path):
    path = tmp_path / "x.mcap"
    path.write_bytes(b"keep")
    _, err = check(gyrocal.simulate, [path], {"duration": 0.02, "bin": 8, "frames_per_marker": 0}, bad={str(path)})
    assert isinstance(err, FileExistsError) and path.read_bytes() == b"keep"


# ---------------------------------------------------------------------------------------------
# Every entry point: unknown keywords, missing and extra arguments


def entry_points():
    s, c = SENSOR, CAMS[0]
    rot = np.eye(3)
    return {
        "Sensor": (gyrocal.Sensor, (576, 576, 0.023, 0.023, 576, 384)),
        "Sensor.from_dict": (gyrocal.Sensor.from_dict, (s.to_dict(),)),
        "Camera": (gyrocal.Camera, (s, 16.0, 0.0, 287.5, 191.5, 1.0, rot, [0, 0, 2000.0])),
        "Camera.project": (c.project, ([0.0, 0.0, 0.0],)),
        "Camera.undistort": (c.undistort, ([1.0, 2.0],)),
        "Camera.back_project": (c.back_project, ([1.0, 2.0],)),
        "Camera.from_opencv": (gyrocal.Camera.from_opencv, (s, [[500, 0, 287.5], [0, 500, 191.5], [0, 0, 1]], [0, 0, 0, 0, 0])),
        "Camera.from_dict": (gyrocal.Camera.from_dict, (c.to_dict(),)),
        "rotation_from_euler": (gyrocal.rotation_from_euler, (0.1, 0.2, 0.3)),
        "triangulate": (gyrocal.triangulate, (CAMS, observed(np.zeros((1, 3))))),
        "attitude": (gyrocal.attitude, (spot_frame(0.1, 0.0, 0.0)[None], 5 * DEG, -5 * DEG)),
        "euler_to_matrix": (gyrocal.euler_to_matrix, (0.1, 0.2, 0.3)),
        "euler_to_quaternion": (gyrocal.euler_to_quaternion, (0.1, 0.2, 0.3)),
        "euler_to_scipy_quat": (gyrocal.euler_to_scipy_quat, (0.1, 0.2, 0.3)),
        "matrix_to_euler": (gyrocal.matrix_to_euler, (rot,)),
        "quaternion_to_euler": (gyrocal.quaternion_to_euler, ([1.0, 0, 0, 0],)),
        "Attitude": (gyrocal.Attitude, ([0.1, 0.2, 0.3],)),
        "Attitude.from_dict": (gyrocal.Attitude.from_dict, ({"euler": [[0.1, 0.2, 0.3]], "cov": None, "t": None},)),
        "calibrate_gyro": (gyrocal.calibrate_gyro, ([0.0], [[0.0, 0.0, 0.0]], [0.0], [[0.0, 0.0, 0.0]])),
        "calibrate_tsai": (gyrocal.calibrate_tsai, (np.zeros((0, 3)), np.zeros((0, 2)), s)),
        "read_recording": (gyrocal.read_recording, ("missing.mcap",)),
        "simulate": (gyrocal.simulate, ("unused.mcap",)),
    }


@pytest.mark.parametrize("name", sorted(entry_points()))
def test_unknown_keywords_and_wrong_arity(name):
    fn, args = entry_points()[name]
    _, err = check(fn, args, {"no_such_argument": 1}, bad={"no_such_argument"})
    assert isinstance(err, TypeError)
    _, err = check(fn, args + (None,) * 12, bad={"positional", "arguments", "argument"})
    assert isinstance(err, TypeError)
    if args:
        _, err = check(fn, (), bad={"missing", "required", "argument", "arguments"})
        assert isinstance(err, TypeError)


def test_fixtures_are_valid(calibrated, gyro_cal, recording):
    """The valid inputs the fuzzers start from do succeed (otherwise the tests above would only
    ever see errors)."""
    assert calibrated.n_rejected >= 1 and calibrated.to_dict()["calibration"]["rejection"]
    assert gyro_cal.intervals > 0
    truth, _ = recording
    rec = gyrocal.read_recording(truth["recording"], rig=truth["rig"])
    assert len(rec["t"]) > 0 and len(rec["gyro_t"]) > 0
    angles_, _ = gyrocal.attitude(spot_frame(0.3, -0.2, 0.1)[None], 5 * DEG, -5 * DEG, sigma=0.1)
    np.testing.assert_allclose(angles_[0], [0.3, -0.2, 0.1], atol=1e-9)
    assert os.path.exists(truth["rig"])
