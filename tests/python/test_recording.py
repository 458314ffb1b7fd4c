"""gyrocal.simulate and gyrocal.read_recording: a simulated recording written from Python, read
back as arrays (frames computed from its images, the gyro from its IMU topic) and compared with
its truth; the attitude result written by `gyrocal attitude` read back the same way; the
topic and time filters; the error paths.

The CLI is taken from GYROCAL_BIN (scripts/test.sh sets it) for the attitude-result tests.
"""

import json
import math
import pickle
from pathlib import Path

import numpy as np
import pytest

import gyrocal
from test_attitude_output import run_gyrocal
from test_camera import progress_of_other_thread

# Small and fast: binned 4 x 4, 4 s at 100 Hz (shorter runs leave the gyro's 22 parameters
# too loosely determined for the fit to converge reliably), a tactical gyro at 400 Hz.
SIM = dict(duration=4.0, rate=100.0, seed=3, gyro="tactical", bin=4)
# Attitude noise at bin 4: tens of arcsec; the check is against the reported covariance.
SIGMAS = 6.0
FRAME_KEYS = {
    "stamp_ns": (), "t": (), "spots": (4, 3), "spot_cov": (4, 3, 3), "euler": (3,),
    "euler_cov": (3, 3), "quaternion": (4,), "rotation_cov": (3, 3), "position": (3,),
    "position_cov": (3, 3), "chi2": (),
}


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    d = tmp_path_factory.mktemp("pysim")
    truth = gyrocal.simulate(d / "run.mcap", **SIM)
    return truth


@pytest.fixture(scope="module")
def rec(sim):
    return gyrocal.read_recording(sim["recording"], rig=sim["rig"])


def test_simulate_writes_the_files_and_returns_the_truth(sim):
    d = Path(sim["recording"]).parent
    assert sim["recording"] == str(d / "run.mcap")
    assert sim["truth_file"] == str(d / "run.truth.json") and sim["rig"] == str(d / "run.rig.toml")
    assert sim["camera_ids"] == ["cam1", "cam2", "cam3", "cam4"]
    assert sim["camera_files"] == [str(d / f"run.{c}.json") for c in sim["camera_ids"]]
    for p in [sim["recording"], sim["truth_file"], sim["rig"], *sim["camera_files"]]:
        assert Path(p).is_file(), p
    n = 400  # 4 s at 100 Hz
    assert sim["stamp_ns"].shape == (n,) and sim["stamp_ns"].dtype == np.int64
    assert np.all(np.diff(sim["stamp_ns"]) == 10_000_000)
    for key, shape in [("motion_t", (n,)), ("euler", (n, 3)), ("rate_body", (n, 3)), ("position", (n, 3)),
                       ("spots", (n, 4, 3)), ("on_screen", (n, 4))]:
        assert sim[key].shape == shape, key
    assert sim["on_screen"].dtype == bool and sim["on_screen"].all()
    np.testing.assert_allclose(np.diff(sim["motion_t"]), 0.01, rtol=1e-9)
    # The truth file says the same.
    truth = json.loads(Path(sim["truth_file"]).read_text())
    assert truth["seed"] == 3 and len(truth["frames"]) == n
    np.testing.assert_array_equal(sim["euler"], [f["angles_rad"] for f in truth["frames"]])
    np.testing.assert_array_equal(sim["spots"], [f["spots_mm"] for f in truth["frames"]])
    # The calibration sequence: every marker once.
    m = len(truth["calibration_frames"])
    assert m > 20 and sim["marker_world"].shape == (m, 3) and sim["marker_id"].shape == (m,)
    assert set(sim["marker_pixels"]) == set(sim["camera_ids"])
    # Each camera sees the markers it projects: the truth's ideal pixels are the true camera's.
    for cam, cid in zip(sim["cameras"], sim["camera_ids"]):
        px = sim["marker_pixels"][cid]
        seen = ~np.isnan(px[:, 0])
        assert seen.sum() >= 6
        np.testing.assert_allclose(cam.project(sim["marker_world"][seen]), px[seen], atol=1e-9)
    # The spots lie on the screens' planes (x = -+3500 mm): A1, B1 on screen 1.
    np.testing.assert_allclose(sim["spots"][:, [0, 2], 0], -3500.0, atol=1e-6)
    np.testing.assert_allclose(sim["spots"][:, [1, 3], 0], 3500.0, atol=1e-6)


def test_simulate_gyro_truth(sim):
    g = sim["gyro"]
    assert g["topic"] == "/imu"  # the paper rig's topics.gyro
    assert g["K"].shape == (3, 3) and g["bias"].shape == (3,) and g["G"].shape == (3, 3)
    assert g["time_offset"] == 0.0123 and g["rate_hz"] == 400.0
    s = g["stamp_ns"].size
    assert s > 1500 and g["rate_body"].shape == (s, 3) and g["ideal"].shape == (s, 3)
    # The noise-free output is the error model applied to the true rate and gravity.
    assert np.all(np.abs(g["ideal"] - g["rate_body"] @ g["K"].T - g["bias"]) < 1e-3)


def test_read_recording_computes_frames_and_reads_the_gyro(sim, rec):
    assert rec["source"] == "recording" and rec["path"] == sim["recording"]
    n = rec["stamp_ns"].size
    assert n >= 380, rec["skipped_reason"]  # nearly every frame gets a pose
    assert rec["summary"]["posed"] == n and rec["summary"]["frames"] == n + len(rec["skipped_reason"])
    for key, tail in FRAME_KEYS.items():
        assert rec[key].shape == (n, *tail), key
        assert rec[key].flags.c_contiguous and rec[key].flags.writeable, key
    assert rec["stamp_ns"].dtype == np.int64 and rec["t"].dtype == np.float64
    assert rec["epoch_ns"] == rec["stamp_ns"][0]
    np.testing.assert_array_equal(rec["t"], (rec["stamp_ns"] - rec["epoch_ns"]) * 1e-9)
    # Frames against the truth, matched by stamp: within the reported covariance.
    idx = np.searchsorted(sim["stamp_ns"], rec["stamp_ns"])
    np.testing.assert_array_equal(sim["stamp_ns"][idx], rec["stamp_ns"])
    err = rec["euler"] - sim["euler"][idx]
    std = np.sqrt(np.diagonal(rec["euler_cov"], axis1=1, axis2=2))
    assert np.all(np.abs(err) < SIGMAS * std)
    assert np.all(std < math.radians(0.05))
    # The spots: within a millimetre or two of the truth on screens 7 m apart (the detected
    # blob's centre is not exactly the beam's crossing of the screen, and the triangulated
    # point is not held to the screen's plane).
    assert np.all(np.abs(rec["spots"] - sim["spots"][idx]) < 3.0)
    assert np.all(np.linalg.eigvalsh(rec["spot_cov"]) > 0)
    # The quaternion and the matrix agree with the Euler angles.
    q = gyrocal.euler_to_quaternion(rec["euler"][:, 0], rec["euler"][:, 1], rec["euler"][:, 2])
    np.testing.assert_allclose(rec["quaternion"], q, atol=1e-12)
    # The gyro: every sample the simulator wrote, in order.
    g = sim["gyro"]
    assert rec["gyro_topic"] == g["topic"]
    np.testing.assert_array_equal(rec["gyro_stamp_ns"], g["stamp_ns"])
    assert rec["gyro"].shape == (g["stamp_ns"].size, 3) and not rec["gyro_invalid"].any()
    np.testing.assert_array_equal(rec["gyro_t"], (rec["gyro_stamp_ns"] - rec["epoch_ns"]) * 1e-9)
    noise = rec["gyro"] - g["ideal"]
    assert 0 < np.std(noise) < 0.01  # rad/s: the tactical grade's white noise at 400 Hz


def test_read_recording_feeds_calibrate_gyro(sim, rec):
    cal = gyrocal.calibrate_gyro(rec["t"], rec["euler"], rec["gyro_t"], rec["gyro"], euler_cov=rec["euler_cov"])
    g = sim["gyro"]
    # Four seconds at bin 4 fix the clock offset to a fraction of a millisecond.
    assert abs(cal.time_offset - g["time_offset"]) < SIGMAS * cal.std["time_offset"]
    assert cal.std["time_offset"] < 1e-3
    assert np.all(np.abs(cal.K - g["K"]) < SIGMAS * cal.std["K"] + 1e-9)


def test_attitude_class_from_recording(rec):
    att = gyrocal.Attitude.from_recording(rec)
    assert len(att) == rec["t"].size
    np.testing.assert_array_equal(att.euler, rec["euler"])
    np.testing.assert_array_equal(att.t, rec["t"])
    assert pickle.loads(pickle.dumps(att)) == att


def test_topic_and_time_filters(sim, rec):
    g = sim["gyro"]
    only_gyro = gyrocal.read_recording(sim["recording"], rig=sim["rig"], topics=[g["topic"]])
    assert only_gyro["stamp_ns"].size == 0 and only_gyro["summary"] is None
    np.testing.assert_array_equal(only_gyro["gyro"], rec["gyro"])
    # Without a rig: the one IMU topic, epoch its first sample.
    no_rig = gyrocal.read_recording(sim["recording"])
    assert no_rig["stamp_ns"].size == 0 and no_rig["gyro_topic"] == g["topic"]
    assert no_rig["epoch_ns"] == g["stamp_ns"][0] and no_rig["gyro_t"][0] == 0.0
    # One epoch for two reads.
    same = gyrocal.read_recording(sim["recording"], topics=g["topic"], epoch_ns=int(rec["epoch_ns"]))
    np.testing.assert_array_equal(same["gyro_t"], rec["gyro_t"])
    # A log-time window (inclusive).
    start, end = int(sim["stamp_ns"][20]), int(sim["stamp_ns"][39])
    part = gyrocal.read_recording(sim["recording"], rig=sim["rig"], start=start, end=end)
    assert part["stamp_ns"].min() >= start and part["stamp_ns"].max() <= end
    assert part["stamp_ns"].size >= 18 and part["stamp_ns"].size <= 20
    assert part["gyro_stamp_ns"].min() >= start and part["gyro_stamp_ns"].max() <= end
    keep = np.isin(rec["stamp_ns"], part["stamp_ns"])
    np.testing.assert_allclose(part["euler"], rec["euler"][keep], atol=1e-12)


def test_cameras_argument_replaces_the_rig_files(sim, rec):
    # The true cameras given from Python: the same result as the rig's files.
    again = gyrocal.read_recording(sim["recording"], rig=sim["rig"], cameras=sim["cameras"],
                                   start=int(sim["stamp_ns"][0]), end=int(sim["stamp_ns"][9]))
    keep = np.isin(rec["stamp_ns"], again["stamp_ns"])
    np.testing.assert_array_equal(again["euler"], rec["euler"][keep])
    with pytest.raises(ValueError, match="cameras has 2 cameras; the rig has 4"):
        gyrocal.read_recording(sim["recording"], rig=sim["rig"], cameras=sim["cameras"][:2])
    with pytest.raises(ValueError, match=r"cameras\[1\] must be a gyrocal.Camera"):
        gyrocal.read_recording(sim["recording"], rig=sim["rig"], cameras=[sim["cameras"][0], "x", 1, 2])
    with pytest.raises(ValueError, match="cameras needs the rig"):
        gyrocal.read_recording(sim["recording"], cameras=sim["cameras"])


def test_attitude_result_reads_back(sim, rec, tmp_path):
    # The first second only: the CLI under test is a debug build.
    start, end = int(sim["stamp_ns"][0]), int(sim["stamp_ns"][99])
    out = tmp_path / "att.mcap"
    run_gyrocal(["attitude", sim["rig"], sim["recording"], "-o", out, "--csv", tmp_path / "att.csv",
                 "--start-ns", start, "--end-ns", end], cwd=tmp_path)
    rec = gyrocal.read_recording(sim["recording"], rig=sim["rig"], start=start, end=end)
    res = gyrocal.read_recording(out)
    assert res["source"] == "attitude" and res["summary"] is None
    assert res["gyro_topic"] is None and res["gyro"].shape == (0, 3)
    np.testing.assert_array_equal(res["stamp_ns"], rec["stamp_ns"])
    np.testing.assert_array_equal(res["t"], rec["t"])
    np.testing.assert_allclose(res["euler"], rec["euler"], atol=1e-12)
    np.testing.assert_allclose(res["quaternion"], rec["quaternion"], atol=1e-12)
    np.testing.assert_allclose(res["euler_cov"], rec["euler_cov"], rtol=1e-6, atol=1e-24)
    np.testing.assert_allclose(res["rotation_cov"], rec["rotation_cov"], rtol=1e-6, atol=1e-24)
    np.testing.assert_allclose(res["position"], rec["position"], atol=1e-9)
    np.testing.assert_allclose(res["position_cov"], rec["position_cov"], rtol=1e-6, atol=1e-18)
    np.testing.assert_array_equal(res["spots"], rec["spots"])
    np.testing.assert_array_equal(res["spot_cov"], rec["spot_cov"])
    np.testing.assert_allclose(res["chi2"], rec["chi2"], rtol=1e-12)
    np.testing.assert_array_equal(res["skipped_stamp_ns"], rec["skipped_stamp_ns"])
    # The result file and the recording's gyro on one time axis: calibrate from the two files
    # (one second: the clock offset and the scale factors only, the offset searched near 0, as
    # one second of swing is too short to place it anywhere in the overlap).
    gyro = gyrocal.read_recording(sim["recording"], epoch_ns=int(res["epoch_ns"]))
    np.testing.assert_array_equal(gyro["gyro_t"], (gyro["gyro_stamp_ns"] - res["epoch_ns"]) * 1e-9)
    cal = gyrocal.calibrate_gyro(res["t"], res["euler"], gyro["gyro_t"], gyro["gyro"],
                                 euler_cov=res["euler_cov"], terms=["K", "time_offset"],
                                 max_time_offset=0.1)
    assert abs(cal.time_offset - sim["gyro"]["time_offset"]) < 1e-3


def test_long_calls_release_the_gil(sim, tmp_path):
    assert progress_of_other_thread(lambda: gyrocal.read_recording(sim["recording"], rig=sim["rig"])) > 0
    run = lambda: gyrocal.simulate(tmp_path / "g.mcap", duration=0.2, rate=50.0, bin=8, overwrite=True)  # noqa: E731
    assert progress_of_other_thread(run) > 0


def test_simulate_refuses_to_overwrite(tmp_path):
    path = tmp_path / "a.mcap"
    args = dict(duration=0.1, rate=20.0, bin=8, frames_per_marker=0)
    first = gyrocal.simulate(path, **args)
    assert first["gyro"] is None and first["euler"].shape == (2, 3)
    with pytest.raises(FileExistsError, match="a.mcap already exists; pass overwrite=True"):
        gyrocal.simulate(path, **args)
    # Any of its files blocks it, before anything is written.
    path.unlink()
    with pytest.raises(FileExistsError, match=r"a\.truth\.json already exists"):
        gyrocal.simulate(path, **args)
    assert not path.exists()
    again = gyrocal.simulate(path, overwrite=True, seed=2, **args)
    assert not np.array_equal(again["euler"], first["euler"])
    assert gyrocal.read_recording(path)["gyro_topic"] is None


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(duration=-1.0), "duration is -1; it must be finite and positive"),
        (dict(rate=float("nan")), "rate is NaN; it must be finite and positive"),
        (dict(gyro="cheap"), 'gyro must be None, "consumer", "tactical" or "navigation"'),
        (dict(gyro_rate=100.0), "gyro_rate and gyro_clock_offset need a gyro"),
        (dict(gyro="tactical", gyro_rate=0.0), "gyro_rate is 0; it must be finite and positive"),
        (dict(gyro="tactical", gyro_clock_offset=float("inf")), "gyro_clock_offset is inf"),
        (dict(bin=0), "bin is 0"),
        (dict(bin=2, rig="x.toml"), "bin applies to the paper's rig only"),
        (dict(speckle_contrast=1.5), "speckle_contrast"),
        (dict(speckle_f_number=8.0, speckle_contrast=0.3), "speckle_f_number gives the speckle"),
        (dict(laser_wavelength_nm=532.0), "laser_wavelength_nm is for speckle_f_number"),
        (dict(ghost_fraction=float("nan")), "ghost_fraction"),
        (dict(room_light_dn=-1.0), "room_light_dn"),
        (dict(spot_electrons=-5.0), "spot_electrons"),
    ],
)
def test_simulate_errors(tmp_path, kwargs, message):
    with pytest.raises(ValueError, match=message):
        gyrocal.simulate(tmp_path / "s.mcap", **kwargs)
    assert not (tmp_path / "s.mcap").exists()


def test_simulate_renders_what_real_spots_do(tmp_path):
    # The spot effects of `gyrocal simulate`'s flags: a speckled recording's spots carry the
    # speckle's covariance through the pipeline, a clean one's the shot noise's; a blooming
    # sensor is written into the rig.
    args = dict(duration=0.4, rate=100.0, bin=4, seed=5)
    clean = gyrocal.simulate(tmp_path / "clean.mcap", **args)
    speckled = gyrocal.simulate(
        tmp_path / "speckled.mcap", speckle_contrast=0.3, background_ramp_dn=20.0, **args
    )
    std = {}
    for name, sim in [("clean", clean), ("speckled", speckled)]:
        rec = gyrocal.read_recording(sim["recording"], rig=sim["rig"])
        cov = rec["spot_cov"][rec["posed"]] if "posed" in rec else rec["spot_cov"]
        std[name] = np.nanmedian(np.sqrt(np.trace(cov, axis1=-2, axis2=-1)))
    assert std["speckled"] > 3 * std["clean"], std
    bloomed = gyrocal.simulate(tmp_path / "bloom.mcap", blooming=True, spot_electrons=6e5, **args)
    assert "blooming = true" in Path(bloomed["rig"]).read_text()
    assert "blooming = true" not in Path(clean["rig"]).read_text()


def test_read_recording_errors(sim, tmp_path):
    rec = sim["recording"]
    with pytest.raises(FileNotFoundError, match="path: no such file: .*nothing.mcap"):
        gyrocal.read_recording(tmp_path / "nothing.mcap")
    with pytest.raises(FileNotFoundError, match="rig: no such file"):
        gyrocal.read_recording(rec, rig=tmp_path / "nothing.toml")
    with pytest.raises(ValueError, match="path must be a path"):
        gyrocal.read_recording(3)
    with pytest.raises(ValueError, match="no topic /nope"):
        gyrocal.read_recording(rec, topics=["/nope"])
    with pytest.raises(ValueError, match="the attitude needs the images of every camera"):
        gyrocal.read_recording(rec, rig=sim["rig"], topics=[_camera_topic(sim)])
    with pytest.raises(ValueError, match=r"start \(5 ns\) is after end \(4 ns\)"):
        gyrocal.read_recording(rec, start=5, end=4)
    with pytest.raises(ValueError, match="start must be an integer log time in nanoseconds"):
        gyrocal.read_recording(rec, start=1.5)
    with pytest.raises(ValueError, match="end must be a non-negative integer"):
        gyrocal.read_recording(rec, end=-1)
    with pytest.raises(ValueError, match="topics is empty"):
        gyrocal.read_recording(rec, topics=[])
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file")
    with pytest.raises(ValueError, match="bad.mcap"):
        gyrocal.read_recording(bad)
    bad_rig = tmp_path / "bad.rig.toml"
    bad_rig.write_text("name = 3\n")
    with pytest.raises(ValueError, match="bad.rig.toml"):
        gyrocal.read_recording(rec, rig=bad_rig)


def _camera_topic(sim):
    """The first camera's image topic, from the rig the simulation wrote."""
    import re

    text = Path(sim["rig"]).read_text()
    return re.search(r'topic = "([^"]*image[^"]*)"', text).group(1)
