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

One long recording split by time is the other shape: ``attitude_by_time`` gives each worker a
window of the recording (read through its index, with a margin either side so that every frame
of the window is whole and its labels' continuity established), gathers the frames in stamp
order, and ``calibrate_by_time`` fits the gyro once; the poses are those of one process, bit for
bit, and so is the gyro's calibration.

docs/scaling.md describes the cluster's set-up and what was measured here.
"""

from __future__ import annotations

import csv
import importlib
import math
import os
import traceback
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping, Optional, Sequence

__all__ = [
    "Job", "run_one", "run_many", "to_dataframe", "write_table", "repeatability",
    "attitude_window", "attitude_by_time", "calibrate_by_time",
]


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
    # Imported by name: pandas is optional and has no type information of its own.
    pd = importlib.import_module("pandas")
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


# The per-frame arrays of read_recording that a window contributes.
_FRAME_KEYS = ["stamp_ns", "spots", "spot_cov", "euler", "euler_cov", "quaternion",
               "rotation_cov", "position", "position_cov", "chi2"]


def attitude_window(rig, recording, start_ns: int, end_ns: int, margin_ns: int,
                    cameras=None) -> dict:
    """The frames of ``recording`` whose stamps lie in ``[start_ns, end_ns)`` (ns), measured from
    the log times ``[start_ns - margin_ns, end_ns + margin_ns]``: the margin gives the window's
    first frames all their images and the association's continuity from the frames before.
    Returns the per-frame arrays of ``read_recording`` and the skipped frames of the window."""
    import gyrocal
    import numpy as np

    rec = gyrocal.read_recording(
        recording, rig, start=max(0, int(start_ns) - int(margin_ns)),
        end=int(end_ns) + int(margin_ns), cameras=cameras,
    )
    keep = (rec["stamp_ns"] >= start_ns) & (rec["stamp_ns"] < end_ns)
    out: dict[str, Any] = {k: np.asarray(rec[k])[keep] for k in _FRAME_KEYS}
    sk = np.asarray(rec["skipped_stamp_ns"])
    sk_keep = (sk >= start_ns) & (sk < end_ns)
    out["skipped_stamp_ns"] = sk[sk_keep]
    out["skipped_reason"] = [r for r, k in zip(rec["skipped_reason"], sk_keep) if k]
    return out


def attitude_by_time(client, rig, recording, *, windows: int = 0, margin_s: float = 1.0,
                     cameras=None, span_ns=None, retries: int = 2) -> dict:
    """The attitude of every frame of one recording, measured in time windows on the Dask
    ``client``'s workers (each reads only its window's chunks through the MCAP index) and
    gathered in stamp order: the arrays ``read_recording`` gives for the frames (stamp_ns,
    spots, euler, euler_cov, ...), with ``t`` from the first frame's stamp (``epoch_ns``), the
    skipped frames, and the gyro (read once, on one worker).

    windows: how many (default: two per worker); margin_s: how much before and after a window
    is read (s; at least a few frame periods); span_ns: (first, last) log time to cover
    (default: the gyro's first and last stamps). Frames are assigned to windows by their
    header stamp, so none is lost or counted twice."""
    import numpy as np
    import gyrocal

    gyro = client.submit(gyrocal.read_recording, recording, None, pure=False,
                         retries=retries).result()
    if span_ns is None:
        g = np.asarray(gyro["gyro_stamp_ns"])
        if g.size == 0:
            raise ValueError(f"{recording}: no gyro samples to take the span from: give span_ns")
        span_ns = (int(g[0]), int(g[-1]))
    first, last = int(span_ns[0]), int(span_ns[1]) + 1
    n = windows or 2 * max(1, len(client.scheduler_info().get("workers", {})))
    edges = [first + (last - first) * k // n for k in range(n + 1)]
    # The first window also takes what lies before the span, the last what lies after it.
    edges[0], edges[-1] = 0, 2**62
    margin = int(round(margin_s * 1e9))
    futures = [
        client.submit(attitude_window, rig, recording, a, b, margin, cameras, pure=False,
                      retries=retries)
        for a, b in zip(edges[:-1], edges[1:])
    ]
    parts = client.gather(futures)
    out: dict[str, Any] = {k: np.concatenate([p[k] for p in parts]) for k in _FRAME_KEYS}
    order = np.argsort(out["stamp_ns"], kind="stable")
    out = {k: v[order] for k, v in out.items()}
    if out["stamp_ns"].size == 0:
        raise ValueError(f"{recording}: no frame has a pose")
    epoch = int(out["stamp_ns"][0])
    out["epoch_ns"] = epoch
    out["t"] = (out["stamp_ns"] - epoch) * 1e-9
    sk = np.concatenate([p["skipped_stamp_ns"] for p in parts])
    reasons = [r for p in parts for r in p["skipped_reason"]]
    sk_order = np.argsort(sk, kind="stable")
    out["skipped_stamp_ns"] = sk[sk_order]
    out["skipped_reason"] = [reasons[i] for i in sk_order]
    out["gyro_stamp_ns"] = np.asarray(gyro["gyro_stamp_ns"])
    out["gyro_t"] = (out["gyro_stamp_ns"] - epoch) * 1e-9
    out["gyro"] = np.asarray(gyro["gyro"])
    out["gyro_invalid"] = np.asarray(gyro["gyro_invalid"])
    out["windows"] = list(zip(edges[:-1], edges[1:]))
    return out


def calibrate_by_time(client, rig, recording, *, windows: int = 0, margin_s: float = 1.0,
                      cameras=None, span_ns=None, **fit):
    """``attitude_by_time``, then the gyro fitted once against the whole attitude
    (``gyrocal.calibrate_gyro`` with ``fit``'s keywords, e.g. ``terms``, ``max_time_offset``).
    Returns (GyroCalibration, the gathered arrays)."""
    import gyrocal

    a = attitude_by_time(client, rig, recording, windows=windows, margin_s=margin_s,
                         cameras=cameras, span_ns=span_ns)
    ok = ~a["gyro_invalid"]
    cal = gyrocal.calibrate_gyro(a["t"], a["euler"], a["gyro_t"][ok], a["gyro"][ok],
                                 euler_cov=a["euler_cov"], **fit)
    return cal, a
