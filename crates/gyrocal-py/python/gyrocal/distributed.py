"""Many recordings on a Dask cluster: a production line of gyro units.

Each recording (one per gyro unit, possibly several runs per unit) is an independent task that
runs the whole chain (``gyrocal.run``: cameras, self-calibration, attitude, gyro fit and the
reference's uncertainty budget) on whichever worker Dask gives it; the results come back as one
table, one row per run, with every estimated gyro parameter, its total standard uncertainty,
the fit's checks and the pipeline's counts. A recording that fails gives a row with its error;
the others complete. A worker lost mid-run has its task run again elsewhere (``retries``), and
the result is the same, since a run is deterministic.

Dask is optional (``pip install "gyrocal[dask]"``); nothing here imports it until a client is
used, and any ``dask.distributed.Client`` works (a ``LocalCluster`` of worker processes on one
machine, or a cluster whose workers share the recordings' file system)::

    from dask.distributed import Client, LocalCluster
    import gyrocal.distributed as gd

    jobs = [gd.Job(unit="SN 0042", run=1, rig="rig.toml", recording="sn42_run1.mcap"), ...]
    with Client(LocalCluster(n_workers=2, threads_per_worker=1)) as client:
        rows = gd.run_many(client, jobs, terms="K,bias,time_offset")
    table = gd.to_dataframe(rows)                 # pandas
    gd.write_table(rows, "results.csv")           # or .parquet (pyarrow)
    print(gd.repeatability(rows))                 # per unit: spread of runs / reported std

docs/scaling.md describes the cluster's set-up and what was measured here.
"""

from __future__ import annotations

import csv
import math
import os
import traceback
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping, Optional, Sequence

__all__ = ["Job", "run_one", "run_many", "to_dataframe", "write_table", "repeatability"]


@dataclass(frozen=True)
class Job:
    """One run of the chain on one recording.

    unit: the gyro unit's name (its serial number, say); run: the run's number or name for that
    unit; rig and recording: paths the workers can read (a shared file system); output_dir:
    None (results in a temporary directory, removed) or where the worker writes the run's files.
    """

    unit: str
    run: Any
    rig: str
    recording: str
    output_dir: Optional[str] = None
    options: Mapping[str, Any] = field(default_factory=dict)


# The row's columns before the parameters', in order.
BASE_COLUMNS = [
    "unit", "run", "recording", "status", "error", "frames", "posed", "self_calibrated",
    "chi2_per_dof", "residual_rms_arcsec", "rate_noise", "linearity_holds", "worker",
]


def run_one(job: Job, options: Mapping[str, Any]) -> dict:
    """Runs ``gyrocal.run`` for one job and returns its row (never raises for the recording's
    own problems: they go in the row's ``status`` and ``error``)."""
    import gyrocal

    row: dict[str, Any] = {c: None for c in BASE_COLUMNS}
    row.update(unit=job.unit, run=job.run, recording=os.fspath(job.recording),
               worker=f"{os.uname().nodename}:{os.getpid()}")
    kwargs = {**options, **job.options}
    try:
        result = gyrocal.run(job.rig, job.recording, job.output_dir, **kwargs)
    except (OSError, ValueError, RuntimeError) as e:
        row.update(status="error", error=f"{type(e).__name__}: {e}")
        return row
    except Exception as e:  # a bug, not the data: keep the trace for the report
        row.update(status="error", error="".join(traceback.format_exception_only(type(e), e)).strip())
        return row
    cal = result.gyro
    summary = result.summary
    linearity = cal.linearity
    row.update(
        status="ok",
        frames=summary["frames"],
        posed=summary["posed"],
        self_calibrated=result.self_calibrated,
        chi2_per_dof=cal.chi2 / max(cal.dof, 1),
        residual_rms_arcsec=math.degrees(cal.residual_rms) * 3600.0,
        rate_noise=cal.rate_noise,
        linearity_holds=None if linearity is None else bool(linearity["holds"]),
    )
    # One column per estimated parameter (GyroCalibration's own table: its names and units),
    # and its total standard uncertainty (the fit's alone when the run made no budget).
    table = cal.to_dataframe()
    has_total = "std_total" in table.columns
    for name, p in table.iterrows():
        if not bool(p["estimated"]):
            continue
        row[name] = float(p["value"])
        row[f"{name}_std_total"] = float(p["std_total"] if has_total else p["std"])
    return row


def run_many(client, jobs: Iterable[Job], *, retries: int = 2, **options) -> list:
    """Runs every job on the Dask ``client``'s workers; returns their rows in the jobs' order.

    options: ``gyrocal.run``'s keyword arguments for every job (a job's own ``options`` win),
    e.g. ``terms="K,bias,time_offset"``, ``self_calibration=False``. ``retries``: how often
    Dask runs a task again whose worker was lost. Each task is marked impure (a recording on
    disk may change between calls)."""
    jobs = list(jobs)
    if not jobs:
        return []
    for j in jobs:
        if not isinstance(j, Job):
            raise TypeError(f"run_many: jobs must be gyrocal.distributed.Job, not {type(j).__name__}")
    futures = [client.submit(run_one, j, dict(options), pure=False, retries=retries) for j in jobs]
    return client.gather(futures)


def _columns(rows: Sequence[Mapping[str, Any]]) -> list:
    params = []
    for r in rows:
        for k in r:
            if k not in BASE_COLUMNS and k not in params:
                params.append(k)
    return BASE_COLUMNS + params


def to_dataframe(rows: Sequence[Mapping[str, Any]]):
    """The rows as a pandas DataFrame (pandas is optional: ImportError without it)."""
    import pandas as pd

    return pd.DataFrame(list(rows), columns=_columns(rows))


def write_table(rows: Sequence[Mapping[str, Any]], path, *, overwrite: bool = False) -> None:
    """Writes the rows as CSV (``.csv``) or Parquet (``.parquet``, needs pyarrow), never over an
    existing file unless ``overwrite``."""
    path = os.fspath(path)
    if os.path.exists(path) and not overwrite:
        raise FileExistsError(f"{path} exists; pass overwrite=True to replace it")
    tmp = f"{path}.partial-{os.getpid()}"
    try:
        if path.endswith(".parquet"):
            to_dataframe(rows).to_parquet(tmp, index=False)
        elif path.endswith(".csv"):
            cols = _columns(rows)
            with open(tmp, "w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=cols)
                w.writeheader()
                for r in rows:
                    w.writerow({c: r.get(c) for c in cols})
        else:
            raise ValueError(f"write_table: {path}: give a .csv or .parquet file name")
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def repeatability(rows: Sequence[Mapping[str, Any]]) -> list:
    """Run-to-run repeatability per unit: for each unit with two or more successful runs and
    each estimated parameter, the mean, the runs' standard deviation (the spread), the mean
    reported total standard uncertainty, and their ratio (about 1 or below when the reported
    uncertainty covers what repeating the calibration shows; well above 1, it does not)."""
    by_unit: dict = {}
    for r in rows:
        if r.get("status") == "ok":
            by_unit.setdefault(r["unit"], []).append(r)
    out = []
    for unit, runs in by_unit.items():
        if len(runs) < 2:
            continue
        params = [k for k in runs[0] if k.endswith("_std_total")]
        for p in params:
            name = p[: -len("_std_total")]
            vals = [r[name] for r in runs if r.get(name) is not None]
            stds = [r[p] for r in runs if r.get(p) is not None]
            if len(vals) < 2:
                continue
            mean = sum(vals) / len(vals)
            spread = math.sqrt(sum((v - mean) ** 2 for v in vals) / (len(vals) - 1))
            reported = sum(stds) / len(stds)
            out.append({
                "unit": unit, "parameter": name, "runs": len(vals), "mean": mean,
                "spread": spread, "reported_std": reported,
                "ratio": spread / reported if reported > 0 else math.inf,
            })
    return out
