"""gyrocal.run, the whole chain of `gyrocal run` from Python, and the optical reference's
uncertainty budget it carries on its GyroCalibration: the files it writes, std_total against
std, the budget's sources, GyroCalibration.load of gyro.json (the Python run's and the CLI's),
the round trips, and the errors.

A short simulated recording (2 s at 100 Hz, binned 4 x 4, a tactical gyro); the clock offset
is searched within 0.5 s and G is not estimated, as the CLI's tests of `run` do. The CLI is
taken from GYROCAL_BIN (scripts/test.sh sets it).
"""

import json
import pickle

import numpy as np
import pytest

import gyrocal
from test_attitude_output import run_gyrocal

SIM = dict(duration=2.0, rate=100.0, seed=7, gyro="tactical", bin=4)
FIT = dict(terms=["K", "bias", "time_offset"], max_time_offset=0.5)
CLI_FIT = ["--terms", "K,bias,time_offset", "--max-time-offset-s", "0.5"]
STD_KEYS = ("K", "bias", "G", "time_offset")


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    return gyrocal.simulate(tmp_path_factory.mktemp("run-budget") / "sim.mcap", **SIM)


@pytest.fixture(scope="module")
def out(tmp_path_factory):
    return tmp_path_factory.mktemp("run-budget-out")


@pytest.fixture(scope="module")
def result(sim, out):
    return gyrocal.run(sim["rig"], sim["recording"], out / "py", **FIT)


def test_run_writes_the_files_of_the_cli(result, out):
    d = out / "py"
    names = {p.name for p in d.iterdir()}
    cameras = {f"{c}.json" for c in result.cameras}
    assert names == cameras | {"rig-adjustment.json", "attitude.mcap", "attitude.csv", "gyro.json"}
    assert result.self_calibrated
    files = result.files
    assert files["gyro"] == d / "gyro.json" and files["adjustment"] == d / "rig-adjustment.json"
    assert [p.name for p in files["cameras"]] == [f"{c}.json" for c in result.cameras]
    assert result.summary["posed"] > 100
    att = result.attitude
    assert isinstance(att, gyrocal.Attitude) and len(att) == result.summary["posed"]
    assert att.t[0] == 0.0 and att.cov.shape == (len(att), 3, 3)
    assert all(isinstance(c, gyrocal.Camera) for c in result.cameras.values())
    assert "RunResult(" in repr(result) and "self-calibrated" in repr(result)


def test_total_std_covers_the_statistical_and_adds_the_reference(result):
    g = result.gyro
    assert isinstance(g, gyrocal.GyroCalibration)
    for key in STD_KEYS:
        std = np.asarray(g.std[key])
        ref = np.asarray(g.std_reference[key])
        total = np.asarray(g.std_total[key])
        assert np.all(total >= std), key
        assert np.all(ref >= 0.0), key
        # Independent: the total's variance is the statistical plus the reference's.
        np.testing.assert_allclose(total**2, std**2 + ref**2, rtol=1e-9, atol=1e-300)
    # The reference matters here: the scale factors' reference share is not negligible.
    assert np.all(np.diag(g.std_reference["K"]) > 0.0)


def test_the_budget_splits_the_reference_by_source(result):
    g = result.gyro
    assert "camera calibration" in g.budget_sources and "spot frames" in g.budget_sources
    assert set(g.budget) == set(g.budget_sources)
    for key in STD_KEYS:
        shares = sum(np.asarray(g.budget[s][key]) ** 2 for s in g.budget_sources)
        np.testing.assert_allclose(shares, np.asarray(g.std_reference[key]) ** 2, rtol=1e-6,
                                   atol=1e-30)
    assert g.budget["spot frames"]["K"].shape == (3, 3)
    # Each source taken as exact says why.
    assert all(isinstance(e, str) and "(" in e for e in g.exact_sources)


def test_load_of_the_runs_gyro_json_is_the_run(result):
    loaded = gyrocal.GyroCalibration.load(result.files["gyro"])
    assert loaded == result.gyro
    assert loaded.budget_sources == result.gyro.budget_sources
    assert loaded.exact_sources == result.gyro.exact_sources


def test_load_of_the_clis_gyro_json_gives_the_same_numbers(sim, out, result):
    run_gyrocal(["run", sim["rig"], sim["recording"], "-o", out / "cli", "--quiet", *CLI_FIT],
                cwd=out)
    cli = gyrocal.GyroCalibration.load(out / "cli" / "gyro.json")
    py = result.gyro
    assert cli.budget_sources == py.budget_sources and cli.exact_sources == py.exact_sources
    for name in ("K", "bias", "time_offset"):
        np.testing.assert_allclose(getattr(cli, name), getattr(py, name), rtol=1e-9, atol=1e-15)
    for which in ("std", "std_reference", "std_total"):
        for key in STD_KEYS:
            np.testing.assert_allclose(np.asarray(getattr(cli, which)[key]),
                                       np.asarray(getattr(py, which)[key]), rtol=1e-9, atol=1e-20,
                                       err_msg=f"{which}[{key}]")
    for s in py.budget_sources:
        np.testing.assert_allclose(cli.budget[s]["K"], py.budget[s]["K"], rtol=1e-9, atol=1e-20)
    # The same cameras and self-calibration files as the Python run's.
    for c in result.cameras:
        assert json.loads((out / "cli" / f"{c}.json").read_text()) == json.loads(
            (out / "py" / f"{c}.json").read_text())


def test_round_trips_keep_the_budget(result):
    g = result.gyro
    d = g.to_dict()
    assert d["budget_std"]["sources"][0]["name"] == g.budget_sources[0]
    assert gyrocal.GyroCalibration.from_dict(d) == g
    assert gyrocal.GyroCalibration.from_dict(json.loads(json.dumps(d))) == g
    assert pickle.loads(pickle.dumps(g)) == g
    np.testing.assert_array_equal(np.asarray(d["std_total"]["K"]), g.std_total["K"])
    # A dict without the budget (an older one) is a result without it.
    old = {k: v for k, v in d.items() if k not in ("std_reference", "std_total", "budget_std")}
    plain = gyrocal.GyroCalibration.from_dict(old)
    assert plain.std_reference is None and plain.std_total is None and plain.budget is None
    assert plain.budget_sources == () and plain.exact_sources == ()
    assert "std_total" not in repr(plain) and "std_total" in repr(g)


def test_the_table_has_the_reference_and_total_columns(result):
    pytest.importorskip("pandas")
    df = result.gyro.to_dataframe()
    for col in ("std", "std_reference", "std_total", "std spot frames", "std camera calibration"):
        assert col in df.columns, col
    assert (df["std_total"] >= df["std"]).all()
    assert df.loc["K11", "std_total"] == result.gyro.std_total["K"][0, 0]


def test_without_output_dir_the_same_run_leaves_nothing(sim, result):
    reports = []
    again = gyrocal.run(sim["rig"], sim["recording"], progress=lambda d, t: reports.append((d, t)),
                        **FIT)
    assert again.files is None
    assert again.gyro == result.gyro
    assert again.attitude == result.attitude
    assert reports and reports[-1] == (100, 100)
    assert all(t == 100 for _, t in reports)
    assert [d for d, _ in reports] == sorted(d for d, _ in reports)


def test_each_camera_on_its_own_has_no_spot_frames(sim, tmp_path):
    r = gyrocal.run(sim["rig"], sim["recording"], tmp_path / "own", self_calibration=False, **FIT)
    assert not r.self_calibrated and r.files["adjustment"] is None
    assert not (tmp_path / "own" / "rig-adjustment.json").exists()
    assert "camera calibration" in r.gyro.budget_sources
    assert "spot frames" not in r.gyro.budget_sources
    assert gyrocal.GyroCalibration.load(r.files["gyro"]) == r.gyro


def test_an_existing_result_is_not_replaced_without_force(sim, out, result):
    gyro_json = out / "py" / "gyro.json"
    before = gyro_json.read_bytes()
    with pytest.raises(FileExistsError, match="gyro.json.*force=True"):
        gyrocal.run(sim["rig"], sim["recording"], out / "py", **FIT)
    assert gyro_json.read_bytes() == before


def test_bad_inputs_raise_clear_errors(sim, tmp_path):
    with pytest.raises(FileNotFoundError, match="rig.*nowhere.rig.toml"):
        gyrocal.run(tmp_path / "nowhere.rig.toml", sim["recording"])
    with pytest.raises(FileNotFoundError, match="recording.*nowhere.mcap"):
        gyrocal.run(sim["rig"], tmp_path / "nowhere.mcap")
    with pytest.raises(ValueError, match="unknown term"):
        gyrocal.run(sim["rig"], sim["recording"], terms=["K", "drift"])
    with pytest.raises(ValueError, match="max_time_offset"):
        gyrocal.run(sim["rig"], sim["recording"], max_time_offset=-1.0)
    bad_rig = tmp_path / "bad.rig.toml"
    bad_rig.write_text("this is not toml = [")
    with pytest.raises(ValueError, match="bad.rig.toml"):
        gyrocal.run(bad_rig, sim["recording"])


def test_load_names_a_file_that_is_not_a_gyro_report(result, tmp_path):
    with pytest.raises(FileNotFoundError, match="missing.json"):
        gyrocal.GyroCalibration.load(tmp_path / "missing.json")
    not_json = tmp_path / "notes.json"
    not_json.write_text("not json")
    with pytest.raises(ValueError, match="notes.json.*not a gyro report"):
        gyrocal.GyroCalibration.load(not_json)
    # Another of the run's files.
    with pytest.raises(ValueError, match="rig-adjustment.json.*not a gyro report"):
        gyrocal.GyroCalibration.load(result.files["adjustment"])
    # A report without its fit (written before gyro.json held one).
    report = json.loads(result.files["gyro"].read_text())
    del report["fit"]
    old = tmp_path / "old.json"
    old.write_text(json.dumps(report))
    with pytest.raises(ValueError, match="old.json.*no `fit`"):
        gyrocal.GyroCalibration.load(old)
    # A budget of the wrong size.
    report = json.loads(result.files["gyro"].read_text())
    report["budget_std"]["std_total"] = [1.0]
    short = tmp_path / "short.json"
    short.write_text(json.dumps(report))
    with pytest.raises(ValueError, match="short.json.*budget_std: std_total has 1 values"):
        gyrocal.GyroCalibration.load(short)
    d = result.gyro.to_dict()
    d["budget_std"]["sources"][0]["name"] = "the weather"
    with pytest.raises(ValueError, match=r"budget_std.*the weather"):
        gyrocal.GyroCalibration.from_dict(d)


def test_an_interrupted_run_leaves_no_report_and_the_next_one_runs(sim, tmp_path):
    def stop(done, total):
        raise KeyboardInterrupt  # as Ctrl-C at the first progress report

    d = tmp_path / "stopped"
    with pytest.raises(KeyboardInterrupt):
        gyrocal.run(sim["rig"], sim["recording"], d, progress=stop, **FIT)
    # Each output is absent or complete: no report, no temporary file.
    expected = {"cam1.json", "cam2.json", "cam3.json", "cam4.json", "rig-adjustment.json",
                "attitude.mcap", "attitude.csv"}
    assert not (d / "gyro.json").exists()
    assert {p.name for p in d.iterdir()} <= expected
    # The stop request was withdrawn: the same call runs to its end.
    r = gyrocal.run(sim["rig"], sim["recording"], d, force=True, **FIT)
    assert (d / "gyro.json").is_file() and r.gyro.budget_sources
