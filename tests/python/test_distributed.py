"""gyrocal.distributed on a Dask LocalCluster of two worker processes: a production line of
recordings run as independent tasks gives the single-process results, one row per run; a worker
killed mid-run has its task run again with the same result; a recording that fails has its
error in its row while the others complete; the table goes to CSV and Parquet; repeatability
compares the runs' spread with their reported uncertainty; and one recording split by time
into windows gives the poses and the gyro calibration of a single process, bit for bit.

Small recordings (1.5 s at 100 Hz, binned 4 x 4, a tactical gyro), seconds each.
"""

import csv
import math
import os
import signal
import time

import pytest

import gyrocal
import gyrocal.distributed as gd

distributed = pytest.importorskip("dask.distributed")

SIM = dict(duration=1.5, rate=100.0, gyro="tactical", bin=4)
FIT = dict(terms=["K", "bias", "time_offset"], max_time_offset=0.5)


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    d = tmp_path_factory.mktemp("line")
    # Two units: unit A twice (different seeds: two runs of the same rig and gyro grade), B once.
    out = []
    for unit, run, seed in [("A", 1, 11), ("A", 2, 12), ("B", 1, 21)]:
        sim = gyrocal.simulate(d / f"{unit}{run}.mcap", seed=seed, **SIM)
        out.append(gd.Job(unit=unit, run=run, rig=str(sim["rig"]), recording=str(sim["recording"])))
    return out


@pytest.fixture(scope="module")
def client():
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                       dashboard_address=None)
    with distributed.Client(cluster) as c:
        yield c
    cluster.close()


@pytest.fixture(scope="module")
def local_rows(recordings):
    return [gd.run_one(j, FIT) for j in recordings]


def same(a, b):
    keys = set(a) | set(b)
    return all(k == "worker" or a.get(k) == b.get(k) for k in keys)


def test_rows_on_the_cluster_equal_the_single_process_ones(client, recordings, local_rows):
    rows = gd.run_many(client, recordings, **FIT)
    assert [r["status"] for r in rows] == ["ok"] * 3, [r["error"] for r in rows]
    for r, l in zip(rows, local_rows):
        assert same(r, l), {k: (r.get(k), l.get(k)) for k in r if r.get(k) != l.get(k)}
    assert all(":" in r["worker"] for r in rows)
    r = rows[0]
    assert r["posed"] > 100 and r["K11"] == pytest.approx(1.0, abs=0.01)
    assert r["K11_std_total"] > 0 and "G11" not in r


def test_a_failing_recording_reports_its_error_and_the_others_complete(client, recordings, tmp_path):
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(b"not an mcap file")
    jobs = [recordings[0], gd.Job(unit="C", run=1, rig=recordings[0].rig, recording=str(broken))]
    rows = gd.run_many(client, jobs, **FIT)
    assert rows[0]["status"] == "ok"
    assert rows[1]["status"] == "error" and "broken.mcap" in rows[1]["error"], rows[1]


def test_a_worker_killed_mid_run_changes_nothing(client, recordings, local_rows):
    futures = [client.submit(gd.run_one, j, FIT, pure=False, retries=2) for j in recordings]
    # Kill a worker process while the tasks run: its task goes to the other worker.
    deadline = time.time() + 60
    while time.time() < deadline and not any(client.processing().values()):
        time.sleep(0.05)
    busy = [w for w, tasks in client.processing().items() if tasks]
    assert busy, "no worker started a task"
    pids = client.run(os.getpid, workers=[busy[0]])
    os.kill(pids[busy[0]], signal.SIGKILL)
    rows = client.gather(futures)
    for r, l in zip(rows, local_rows):
        assert same(r, l)


def test_the_table_goes_to_csv_and_parquet_and_shows_repeatability(local_rows, tmp_path):
    path = tmp_path / "line.csv"
    gd.write_table(local_rows, path)
    with open(path, newline="") as f:
        back = list(csv.DictReader(f))
    assert [r["unit"] for r in back] == ["A", "A", "B"]
    assert float(back[0]["K11"]) == pytest.approx(local_rows[0]["K11"], rel=1e-12)
    with pytest.raises(FileExistsError):
        gd.write_table(local_rows, path)
    pd = pytest.importorskip("pandas")
    pytest.importorskip("pyarrow")
    pq = tmp_path / "line.parquet"
    gd.write_table(local_rows, pq)
    df = pd.read_parquet(pq)
    assert list(df["unit"]) == ["A", "A", "B"] and df["K11"].iloc[1] == local_rows[1]["K11"]
    rep = gd.repeatability(local_rows)
    assert {r["unit"] for r in rep} == {"A"}  # B has one run
    k11 = next(r for r in rep if r["parameter"] == "K11")
    assert k11["runs"] == 2 and k11["spread"] >= 0 and k11["reported_std"] > 0
    assert math.isfinite(k11["ratio"])


# One long recording split by time.

LONG = dict(duration=4.0, rate=100.0, gyro="tactical", bin=4, seed=5)


@pytest.fixture(scope="module")
def long_run(tmp_path_factory):
    sim = gyrocal.simulate(tmp_path_factory.mktemp("long") / "long.mcap", **LONG)
    return sim, list(sim["cameras"])


def test_windows_give_the_single_process_poses_and_gyro_bit_for_bit(client, long_run):
    import numpy as np

    sim, cams = long_run
    whole = gyrocal.read_recording(sim["recording"], sim["rig"], cameras=cams)
    ok = ~whole["gyro_invalid"]
    single = gyrocal.calibrate_gyro(whole["t"], whole["euler"], whole["gyro_t"][ok],
                                    whole["gyro"][ok], euler_cov=whole["euler_cov"], **FIT)
    cal, split = gd.calibrate_by_time(client, sim["rig"], sim["recording"], windows=5,
                                      margin_s=0.5, cameras=cams, **FIT)
    assert len(split["windows"]) == 5
    # Every frame once, in stamp order, with the same pose to the last bit.
    np.testing.assert_array_equal(split["stamp_ns"], whole["stamp_ns"])
    for k in ["euler", "euler_cov", "spots", "spot_cov", "position", "chi2"]:
        np.testing.assert_array_equal(split[k], np.asarray(whole[k]), err_msg=k)
    np.testing.assert_array_equal(split["skipped_stamp_ns"], whole["skipped_stamp_ns"])
    assert split["epoch_ns"] == whole["epoch_ns"]
    np.testing.assert_array_equal(split["gyro_stamp_ns"], whole["gyro_stamp_ns"])
    # The same gyro calibration.
    np.testing.assert_array_equal(cal.K, single.K)
    np.testing.assert_array_equal(cal.bias, single.bias)
    assert cal.time_offset == single.time_offset
