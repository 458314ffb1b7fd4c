"""Real analysts' habits: OpenCV's array shapes, a from_opencv that warns, camera files loaded
and saved, pandas tables, units that look wrong named in the error, one time axis for the
simulation and its recording, Ctrl-C and progress during long calls."""

import math
import os
import pickle
import signal
import subprocess
import sys
import textwrap
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

import gyrocal

SENSOR = gyrocal.Sensor(576, 576, 0.023, 0.023, 576, 384)
SIM = dict(duration=3.0, rate=100.0, seed=5, gyro="tactical", bin=4)


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    return gyrocal.simulate(tmp_path_factory.mktemp("habits") / "run.mcap", **SIM)


@pytest.fixture(scope="module")
def rec(sim):
    return gyrocal.read_recording(sim["recording"], rig=sim["rig"])


@pytest.fixture(scope="module")
def cal(rec):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a short record: outside the linear regime
        return gyrocal.calibrate_gyro(rec["t"], rec["euler"], rec["gyro_t"], rec["gyro"], euler_cov=rec["euler_cov"])


def camera(kappa1=-2e-4):
    rvec = np.array([0.1, -0.2, 0.05])
    return gyrocal.Camera(SENSOR, 16.0, kappa1, 288.0, 192.0, 1.0, rvec, [10.0, -20.0, 1500.0])


# --- 1. OpenCV's shapes --------------------------------------------------------------------


def test_opencv_point_shapes_are_accepted():
    cam = camera()
    world = np.array([[0.0, 0.0, 0.0], [50.0, -30.0, 20.0], [-80.0, 40.0, -10.0]])
    px = cam.project(world)
    np.testing.assert_array_equal(cam.project(world[:, None, :]), px)  # (N, 1, 3)
    np.testing.assert_array_equal(cam.undistort(px[:, None, :]), cam.undistort(px))  # (N, 1, 2)
    o1, d1 = cam.back_project(px[:, None, :])
    o2, d2 = cam.back_project(px)
    np.testing.assert_array_equal(d1, d2)


def test_rvec_and_tvec_columns_are_a_pose():
    cv2 = pytest.importorskip("cv2")
    rvec = np.array([[0.1], [-0.2], [0.05]])  # (3, 1), as cv2.solvePnP returns it
    tvec = np.array([[10.0], [-20.0], [1500.0]])
    cam = gyrocal.Camera(SENSOR, 16.0, 0.0, 288.0, 192.0, 1.0, rvec, tvec)
    np.testing.assert_allclose(cam.rotation, cv2.Rodrigues(rvec)[0], atol=1e-15)
    np.testing.assert_array_equal(cam.translation, tvec.ravel())
    same = gyrocal.Camera(SENSOR, 16.0, 0.0, 288.0, 192.0, 1.0, rvec.T, tvec.T)  # (1, 3)
    assert same == cam
    cv = cam.to_opencv()
    # dist_coeffs as cv2.calibrateCamera returns it: (1, 5).
    back, err = gyrocal.Camera.from_opencv(SENSOR, cv["camera_matrix"], cv["dist_coeffs"][None, :], rvec, tvec)
    np.testing.assert_allclose(back.rotation, cam.rotation, atol=1e-15)
    assert err < 1e-6
    world = np.array([[0.0, 0.0, 0.0], [50.0, -30.0, 20.0]])
    projected, _ = cv2.projectPoints(world, rvec, tvec, cv["camera_matrix"], cv["dist_coeffs"])  # (N, 1, 2)
    np.testing.assert_allclose(cam.project(world), projected.reshape(-1, 2), atol=1e-9)
    assert cam.undistort(projected).shape == (2, 2)


def test_calibrate_tsai_takes_opencv_point_shapes(sim):
    true_cam = sim["cameras"][0]
    px = sim["marker_pixels"][sim["camera_ids"][0]]
    seen = ~np.isnan(px[:, 0])
    world, image = sim["marker_world"][seen], px[seen]
    flat = gyrocal.calibrate_tsai(world, image, true_cam.sensor)
    opencv = gyrocal.calibrate_tsai(world[:, None, :], image[:, None, :], true_cam.sensor)
    assert opencv == flat


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda c: c.project(np.zeros((3, 5))), r"got shape \(3, 5\) \(points in columns\? transpose it: \.T gives \(5, 3\)\)"),
        (lambda c: c.project(np.zeros((2, 3, 3))), r"reshape to \(N, 3\): \.reshape\(-1, 3\) gives \(6, 3\)"),
        (lambda c: c.undistort(np.zeros((2, 5, 2))), r"pixels must have shape .*reshape to \(N, 2\)"),
        (lambda c: gyrocal.Camera(SENSOR, 16.0, 0.0, 288.0, 192.0, 1.0, np.zeros((3, 2)), [0, 0, 1]),
         r"rotation must be a \(3, 3\) rotation matrix or a rotation vector"),
        (lambda c: gyrocal.Camera(SENSOR, 16.0, 0.0, 288.0, 192.0, 1.0, np.eye(3), np.zeros((1, 1, 3))),
         r"translation must have shape \(3,\), \(3, 1\) or \(1, 3\); got shape \(1, 1, 3\) \(reshape to \(3,\)"),
        (lambda c: gyrocal.Camera.from_opencv(SENSOR, np.eye(3), np.zeros((2, 5))),
         r"dist_coeffs must have shape \(n,\), \(1, n\) or \(n, 1\); got shape \(2, 5\) \(flatten it"),
    ],
)
def test_refused_shapes_say_how_to_fix_them(call, message):
    with pytest.raises(ValueError, match=message):
        call(camera())


# --- 2. from_opencv's tolerance ----------------------------------------------------------


def test_from_opencv_warns_above_the_tolerance():
    k = np.array([[700.0, 0, 288.0], [0, 700.0, 192.0], [0, 0, 1]])
    dist = [-0.12, 0.0, 0.0, 0.0, 0.0]
    with pytest.warns(UserWarning, match=r"only to \d+\.\d{3} px over the image, above tolerance_px = 0\.1 px") as w:
        _, err = gyrocal.Camera.from_opencv(SENSOR, k, dist)
    assert err > 0.1 and f"{err:.3f} px" in str(w[0].message)
    with pytest.raises(ValueError, match=r"above tolerance_px = 0\.1 px"):
        gyrocal.Camera.from_opencv(SENSOR, k, dist, strict=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # within a looser tolerance: silent
        cam, err2 = gyrocal.Camera.from_opencv(SENSOR, k, dist, tolerance_px=5.0, strict=True)
        assert err2 == err
        # A mild distortion is within the default tolerance.
        gyrocal.Camera.from_opencv(SENSOR, k, [-0.001, 0.0, 0.0, 0.0, 0.0], strict=True)
    with pytest.raises(ValueError, match=r"tolerance_px is -1(\.0)?;"):
        gyrocal.Camera.from_opencv(SENSOR, k, dist, tolerance_px=-1.0)


# --- 3. Camera files --------------------------------------------------------------------


def test_camera_files_of_simulate_load(sim):
    for path, true_cam in zip(sim["camera_files"], sim["cameras"]):
        assert gyrocal.Camera.load(path) == true_cam
        assert gyrocal.Camera.load(Path(path)) == true_cam


def test_save_and_load_round_trip_a_calibrated_camera(sim, tmp_path):
    px = sim["marker_pixels"][sim["camera_ids"][1]]
    seen = ~np.isnan(px[:, 0])
    rng = np.random.default_rng(2)
    image = px[seen] + 0.05 * rng.standard_normal((seen.sum(), 2))
    cam = gyrocal.calibrate_tsai(sim["marker_world"][seen], image, sim["cameras"][1].sensor)
    path = tmp_path / "cam.json"
    cam.save(path)
    back = gyrocal.Camera.load(path)
    assert back.to_opencv()["camera_matrix"].tolist() == cam.to_opencv()["camera_matrix"].tolist()
    for name in ("f", "kappa1", "cx", "cy", "sx", "rms_px", "sigma_px", "variant", "free", "n_points", "iterations"):
        assert getattr(back, name) == getattr(cam, name), name
    np.testing.assert_array_equal(back.rotation, cam.rotation)
    np.testing.assert_array_equal(back.covariance, cam.covariance)
    np.testing.assert_array_equal(back.residuals, cam.residuals)
    assert back.std == cam.std
    assert back.initial_camera is None  # camera files do not store it
    assert pickle.loads(pickle.dumps(back)) == back
    # Saving again: never silently over an existing file.
    before = path.read_text()
    with pytest.raises(FileExistsError, match="cam.json already exists; pass overwrite=True"):
        back.save(path)
    assert path.read_text() == before
    sim["cameras"][0].save(path, overwrite=True)
    assert gyrocal.Camera.load(path) == sim["cameras"][0]


def test_camera_file_errors_name_the_file_and_the_field(sim, tmp_path):
    text = Path(sim["camera_files"][0]).read_text()
    bad = tmp_path / "bad.json"
    bad.write_text(text.replace('"f_mm"', '"focal_mm"'))
    with pytest.raises(ValueError, match=r"bad\.json.*focal_mm"):
        gyrocal.Camera.load(bad)
    with pytest.raises(FileNotFoundError, match="missing.json"):
        gyrocal.Camera.load(tmp_path / "missing.json")
    # from_dict on a file's content points to load.
    import json

    with pytest.raises(ValueError, match=r"Camera\.load"):
        gyrocal.Camera.from_dict(json.loads(text))


# --- 4. pandas, slicing, repr, broadcasting -----------------------------------------------


def test_recording_arrays_tables(rec):
    pd = pytest.importorskip("pandas")
    assert isinstance(rec, gyrocal.RecordingArrays) and isinstance(rec, dict)
    frames = rec.to_dataframe()
    assert isinstance(frames, pd.DataFrame) and len(frames) == rec["t"].size
    assert list(frames.columns[:5]) == ["t_s", "stamp_ns", "yaw_rad", "pitch_rad", "roll_rad"]
    np.testing.assert_array_equal(frames["pitch_rad"], rec["euler"][:, 1])
    np.testing.assert_array_equal(frames["roll_std_rad"], np.sqrt(rec["euler_cov"][:, 2, 2]))
    np.testing.assert_array_equal(frames["z_mm"], rec["position"][:, 2])
    gyro = rec.to_dataframe("gyro")
    assert list(gyro.columns) == ["t_s", "stamp_ns", "gyro_x_raw", "gyro_y_raw", "gyro_z_raw", "invalid"]
    np.testing.assert_array_equal(gyro["gyro_y_raw"], rec["gyro"][:, 1])
    with pytest.raises(ValueError, match='stream must be "frames" or "gyro"'):
        rec.to_dataframe("imu")
    again = pickle.loads(pickle.dumps(rec))
    assert isinstance(again, gyrocal.RecordingArrays) and set(again) == set(rec)


def test_attitude_slices_iterates_and_tabulates(rec):
    att = gyrocal.Attitude.from_recording(rec)
    part = att[10:20]
    assert isinstance(part, gyrocal.Attitude) and len(part) == 10
    np.testing.assert_array_equal(part.euler, rec["euler"][10:20])
    np.testing.assert_array_equal(part.cov, rec["euler_cov"][10:20])
    np.testing.assert_array_equal(part.t, rec["t"][10:20])
    np.testing.assert_array_equal(att[-1], rec["euler"][-1])
    mask = rec["euler"][:, 0] > 0
    np.testing.assert_array_equal(att[mask].euler, rec["euler"][mask])
    with pytest.raises(IndexError):
        att[len(att)]
    rows = [row for row in att]
    assert len(rows) == len(att)
    yaw, pitch, roll = rows[3]
    assert (yaw, pitch, roll) == tuple(rec["euler"][3])
    pd = pytest.importorskip("pandas")
    df = att.to_dataframe()
    assert isinstance(df, pd.DataFrame)
    assert list(df.columns) == ["t_s", "yaw_rad", "pitch_rad", "roll_rad", "yaw_std_rad", "pitch_std_rad", "roll_std_rad"]
    assert list(gyrocal.Attitude(rec["euler"]).to_dataframe().columns) == ["yaw_rad", "pitch_rad", "roll_rad"]


def test_gyro_calibration_table_and_repr(cal):
    pd = pytest.importorskip("pandas")
    df = cal.to_dataframe()
    assert isinstance(df, pd.DataFrame) and list(df.index) == list(cal.parameter_names)
    assert df.loc["K22", "value"] == cal.K[1, 1] and df.loc["K22", "std"] == cal.std["K"][1, 1]
    assert df.loc["b3", "value"] == cal.bias[2] and df.loc["G12", "value"] == cal.G[0, 1]
    assert df.loc["dt", "value"] == cal.time_offset and df.loc["dt", "unit"] == "s"
    assert df.loc["K11", "unit"] == "raw/(rad/s)" and df.loc["G33", "unit"] == "raw/(m/s^2)"
    assert df.loc["dt", "estimated"] and not df.loc["br1", "estimated"]
    text = repr(cal)
    for piece in (f"{cal.K[0, 0]:+.6e} +- {cal.std['K'][0, 0]:.1e}", f"{cal.time_offset:+.6e} +- ",
                  "raw/(rad/s)", "bias = [", "raw/(m/s^2)", "time_offset = ", " s,"):
        assert piece in text, piece


def test_to_dataframe_without_pandas_says_so(rec, cal, monkeypatch):
    monkeypatch.setitem(sys.modules, "pandas", None)  # import pandas now raises ImportError
    for table in (rec.to_dataframe, gyrocal.Attitude.from_recording(rec).to_dataframe, cal.to_dataframe):
        with pytest.raises(ImportError, match=r"needs pandas, which gyrocal does not depend on: install it \(pip install pandas\)"):
            table()


def test_euler_to_matrix_broadcasts_scalars():
    yaw = np.linspace(-1, 1, 5)
    m = gyrocal.euler_to_matrix(yaw, 0.2, 0.0)
    assert m.shape == (5, 3, 3)
    np.testing.assert_array_equal(m, gyrocal.euler_to_matrix(yaw, np.full(5, 0.2), np.zeros(5)))
    q = gyrocal.euler_to_quaternion(0.1, np.array([[0.2, 0.3]]), 0.0)
    assert q.shape == (1, 2, 4)
    with pytest.raises(ValueError, match="same shape, or be scalars"):
        gyrocal.euler_to_matrix(np.zeros(3), np.zeros(2), 0.0)


# --- 5. Units in errors -------------------------------------------------------------------


def test_times_in_ms_or_ns_are_named(rec):
    args = [rec["t"], rec["euler"], rec["gyro_t"], rec["gyro"]]
    ms = list(args)
    ms[0] = rec["t"] * 1e3
    with pytest.raises(ValueError, match=r"t_att: its samples are 10(\.0)? apart .* as ms they are 100\.0 Hz: give seconds \(t_att / 1e3\)"):
        gyrocal.calibrate_gyro(*ms)
    ns = list(args)
    ns[2] = rec["gyro_stamp_ns"].astype(float)
    with pytest.raises(ValueError, match=r"t_gyro: .* as ns they are 400\.0 Hz: give seconds \(t_gyro / 1e9\)"):
        gyrocal.calibrate_gyro(*ns)


def test_degrees_are_named(rec):
    with pytest.raises(ValueError, match=r"euler: the pitch .* degrees\? give radians \(np\.radians\(euler\)\)"):
        gyrocal.calibrate_gyro(rec["t"], np.degrees(rec["euler"]), rec["gyro_t"], rec["gyro"])
    with pytest.raises(ValueError, match=r"euler: the pitch .* degrees\?"):
        gyrocal.Attitude(np.degrees(rec["euler"]))
    with pytest.raises(ValueError, match=r"rec\['euler'\]: the pitch .* degrees\?"):
        gyrocal.Attitude.from_recording({**rec, "euler": np.degrees(rec["euler"])})
    with pytest.raises(ValueError, match=r"alpha = 5(\.0)? rad is more than pi/2 from x_d: degrees\?"):
        gyrocal.attitude(rec["spots"][:3], 5.0, -5.0, sigma=0.1)
    with pytest.raises(ValueError, match=r"beta = -5(\.0)? rad"):
        gyrocal.attitude(rec["spots"][:3], math.radians(5), -5.0, sigma=0.1)


# --- 6. One time axis ----------------------------------------------------------------------


def test_simulation_and_recording_share_a_time_axis(sim):
    assert "t" not in sim  # the motion's time has its own name
    rec = gyrocal.read_recording(sim["recording"], rig=sim["rig"], epoch_ns=sim["epoch_ns"])
    idx = np.searchsorted(sim["stamp_ns"], rec["stamp_ns"])
    np.testing.assert_array_equal(rec["t"], sim["motion_t"][idx])
    np.testing.assert_array_equal(sim["motion_t"], (sim["stamp_ns"] - sim["epoch_ns"]) * 1e-9)


# --- 7. rate_noise_psd -----------------------------------------------------------------------


def test_rate_noise_psd_is_a_keyword(rec, cal):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        given = gyrocal.calibrate_gyro(rec["t"], rec["euler"], rec["gyro_t"], rec["gyro"],
                                       euler_cov=rec["euler_cov"], rate_noise_psd=4 * cal.rate_noise_psd)
    assert given.rate_noise == "given" and given.rate_noise_psd == 4 * cal.rate_noise_psd
    # The clock offset's variance is the attitude noise's share plus the rate noise's: four
    # times the rate noise at most doubles its std (were the rate noise alone), and raises it.
    ratio = given.std["time_offset"] / cal.std["time_offset"]
    assert 1.2 < ratio < 2.1, ratio
    with pytest.raises(ValueError, match=r"rate_noise_psd is -1(\.0)?;"):
        gyrocal.calibrate_gyro(rec["t"], rec["euler"], rec["gyro_t"], rec["gyro"], rate_noise_psd=-1.0)


# --- 8. Ctrl-C ---------------------------------------------------------------------------


def run_interrupted(tmp_path, call):
    """Runs `call` (Python source using `out`) in a fresh interpreter, sends it SIGINT once
    the call has started, and returns what the child printed."""
    script = textwrap.dedent(
        f"""
        import os, signal, sys, time
        import gyrocal
        # Python leaves SIGINT ignored when it started ignored (a test run launched in the
        # background by a non-interactive shell): Ctrl-C must reach it here whatever launched it.
        signal.signal(signal.SIGINT, signal.default_int_handler)
        out = sys.argv[1]
        started = time.monotonic()
        print("start", flush=True)
        try:
            {call}
            print("finished", flush=True)
        except KeyboardInterrupt:
            print("interrupted", time.monotonic(), flush=True)
        print("files", sorted(os.listdir(os.path.dirname(out))), flush=True)
        """
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", script, str(tmp_path / "run.mcap")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    assert proc.stdout.readline().strip() == "start"
    time.sleep(1.5)  # well into the call
    sent = time.monotonic()
    proc.send_signal(signal.SIGINT)
    try:
        out, err = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        pytest.fail(f"Ctrl-C did not stop the call within 60 s: {out} {err}")
    return out, err, sent


@pytest.mark.skipif(os.name != "posix", reason="SIGINT to a child process")
def test_ctrl_c_stops_simulate_promptly_and_writes_nothing(tmp_path):
    out, err, sent = run_interrupted(tmp_path, 'gyrocal.simulate(out, duration=120.0, rate=200.0, gyro="tactical", bin=4)')
    assert "PanicException" not in err and "Traceback" not in err, err
    lines = out.splitlines()
    assert lines[0].startswith("interrupted"), out + err
    assert float(lines[0].split()[1]) - sent < 1.0
    assert lines[1] == "files []"  # no partial recording, truth, rig or camera file


@pytest.mark.skipif(os.name != "posix", reason="SIGINT to a child process")
def test_ctrl_c_stops_read_recording_and_calibrate_gyro(sim, tmp_path):
    rec_call = f'gyrocal.read_recording({sim["recording"]!r}, rig={sim["rig"]!r})'
    # A long fit: the recording's attitude over many seconds would take long to simulate, so
    # a synthetic one, the gyro given the Euler angles' rates (roughly the body rates: enough
    # for the fit to start and run; read_recording is interrupted on its own below). The motion
    # is periodic, so the clock offset's search is bounded: unbounded it is ambiguous, an error
    # that a fast start raises before the signal arrives.
    fit_call = textwrap.dedent(
        """
        import numpy as np
        t = np.arange(1_200_000) / 200.0
        e = 0.3 * np.stack([np.sin(0.7 * t), 0.5 * np.sin(1.1 * t), np.sin(0.9 * t)], axis=-1)
        tg = np.arange(2_400_000) / 400.0
        w = 0.3 * np.stack([0.7 * np.cos(0.7 * tg), 0.55 * np.cos(1.1 * tg), 0.9 * np.cos(0.9 * tg)], axis=-1)
        gyrocal.calibrate_gyro(t, e, tg, w[:, ::-1].copy(), max_time_offset=0.05)
        """
    ).strip().replace("\n", "; ")
    out, err, sent = run_interrupted(tmp_path, fit_call)
    assert "PanicException" not in err and "Traceback" not in err, err
    first = out.splitlines()[0]
    assert first.startswith("interrupted"), out + err
    assert float(first.split()[1]) - sent < 1.0
    # read_recording of this short recording may finish before the signal: either way no panic.
    out, err, _ = run_interrupted(tmp_path, rec_call)
    assert "PanicException" not in err and "Traceback" not in err, err


# --- 9. progress ----------------------------------------------------------------------------


def test_progress_callbacks(tmp_path, sim):
    calls = []
    gyrocal.simulate(tmp_path / "p.mcap", duration=1.0, rate=50.0, bin=4, progress=lambda d, t: calls.append((d, t)))
    assert calls and calls[-1][0] == calls[-1][1] and calls[-1][1] > 50
    assert all(a[0] <= b[0] for a, b in zip(calls, calls[1:]))
    calls.clear()
    rec = gyrocal.read_recording(sim["recording"], rig=sim["rig"], progress=lambda d, t: calls.append((d, t)))
    assert calls[-1] == (1000, 1000)
    calls.clear()
    gyrocal.read_recording(sim["recording"], topics=sim["gyro"]["topic"], progress=lambda d, t: calls.append((d, t)))
    assert calls[-1] == (1000, 1000)  # no images: still one report at the end
    calls.clear()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        gyrocal.calibrate_gyro(rec["t"], rec["euler"], rec["gyro_t"], rec["gyro"], progress=lambda d, t: calls.append((d, t)))
    assert calls[-1] == (3, 3)

    def fail(done, total):
        raise RuntimeError("stop here")

    with pytest.raises(RuntimeError, match="stop here"):
        gyrocal.simulate(tmp_path / "q.mcap", duration=30.0, rate=100.0, bin=4, progress=fail)
    assert not list(tmp_path.glob("q.*"))  # stopped, and nothing left
    with pytest.raises(TypeError, match="progress must be None, True, False or a callable"):
        gyrocal.read_recording(sim["recording"], progress="yes")


def test_progress_true_shows_a_tqdm_bar(sim, capsys, monkeypatch):
    pytest.importorskip("tqdm")
    gyrocal.read_recording(sim["recording"], rig=sim["rig"], progress=True)
    assert "read_recording" in capsys.readouterr().err
    monkeypatch.setitem(sys.modules, "tqdm.auto", None)
    with pytest.warns(UserWarning, match=r"tqdm is not installed \(pip install tqdm\)"):
        gyrocal.read_recording(sim["recording"], topics=sim["gyro"]["topic"], progress=True)
