#!/usr/bin/env python3
"""Times a production line of simulated recordings on a Dask LocalCluster with one worker
process and with two (docs/scaling.md): the same jobs, the same rows, the wall time and the
speed-up. Needs the wheel and `pip install "gyrocal[dask]"`.

    python scripts/scaling.py [--recordings 6] [--duration 3] [--bin 4]
"""

import argparse
import tempfile
import time
from pathlib import Path

import gyrocal
import gyrocal.distributed as gd
from dask.distributed import Client, LocalCluster

FIT = dict(terms=["K", "bias", "time_offset"], max_time_offset=0.5)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--recordings", type=int, default=6)
    ap.add_argument("--duration", type=float, default=3.0, help="seconds of spots each")
    ap.add_argument("--bin", type=int, default=4)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        jobs = []
        for k in range(a.recordings):
            sim = gyrocal.simulate(Path(d) / f"u{k}.mcap", seed=100 + k, duration=a.duration,
                                   rate=100.0, gyro="tactical", bin=a.bin)
            jobs.append(gd.Job(unit=f"U{k // 2}", run=k % 2 + 1, rig=str(sim["rig"]),
                               recording=str(sim["recording"])))
        results = {}
        for workers in (1, 2):
            with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                              dashboard_address=None) as cluster, Client(cluster) as client:
                gd.run_many(client, jobs[:1], **FIT)  # warm the workers' imports
                t = time.perf_counter()
                rows = gd.run_many(client, jobs, **FIT)
                results[workers] = (time.perf_counter() - t, rows)
        same = all(
            {k: v for k, v in r1.items() if k != "worker"} == {k: v for k, v in r2.items() if k != "worker"}
            for r1, r2 in zip(results[1][1], results[2][1])
        )
        print(f"{a.recordings} recordings of {a.duration} s at 100 Hz, bin {a.bin}")
        print("| workers | wall time (s) | per recording (s) | speed-up |")
        print("|---|---|---|---|")
        for w, (t, _) in results.items():
            print(f"| {w} | {t:.1f} | {t / a.recordings:.2f} | {results[1][0] / t:.2f} |")
        print(f"rows identical with one and two workers: {same}")


if __name__ == "__main__":
    main()
