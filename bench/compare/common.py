"""Helpers shared by the comparisons: timing, subprocesses, the machine's description."""

import json
import os
import platform
import subprocess
import time


def best_time(fn, repeat):
    """Best (smallest) wall time in seconds of `repeat` calls of `fn`, and the last result.

    On a shared machine the fastest run is the least disturbed one; both sides of every
    comparison are timed this way (alternating, with `best_times`, when both are Python
    calls), the Rust side by `peers` with the same rule.
    """
    best, result = float("inf"), None
    for _ in range(max(1, repeat)):
        t0 = time.perf_counter()
        result = fn()
        best = min(best, time.perf_counter() - t0)
    return best, result


def best_times(fns, repeat):
    """Best wall time in seconds of each of `fns` over `repeat` rounds, and each last result.

    The calls alternate (one of each per round), so that a slow spell of a shared machine falls
    on both sides of a comparison alike instead of on whichever side ran during it.
    """
    best = [float("inf")] * len(fns)
    results = [None] * len(fns)
    for _ in range(max(1, repeat)):
        for i, fn in enumerate(fns):
            t0 = time.perf_counter()
            results[i] = fn()
            best[i] = min(best[i], time.perf_counter() - t0)
    return best, results


def run_json(cmd, **kwargs):
    """Runs a command that prints one JSON object on stdout and returns it."""
    proc = subprocess.run(cmd, check=False, capture_output=True, text=True, **kwargs)
    if proc.returncode != 0:
        raise RuntimeError(
            f"command failed ({proc.returncode}): {' '.join(map(str, cmd))}\n{proc.stderr}"
        )
    return json.loads(proc.stdout)


def run_quiet(cmd):
    """Runs a command, failing with its output when it fails."""
    proc = subprocess.run(cmd, check=False, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(
            f"command failed ({proc.returncode}): {' '.join(map(str, cmd))}\n"
            f"{proc.stdout}\n{proc.stderr}"
        )


def machine():
    """CPU model, core count, memory, OS and load: what the table's numbers were measured on."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    mem = None
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemTotal"):
                    mem = int(line.split()[1]) / 2**20
                    break
    except OSError:
        pass
    load = os.getloadavg() if hasattr(os, "getloadavg") else None
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "memory_gib": round(mem, 1) if mem else None,
        "os": f"{platform.system()} {platform.release()}",
        "python": platform.python_version(),
        "load": [round(x, 2) for x in load] if load else None,
        "date_utc": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
    }


def warm(path):
    """Reads the file once, untimed, so that whatever reads it next finds it in the page cache
    (whichever ran first would otherwise pay for the disk)."""
    with open(path, "rb") as f:
        while f.read(16 << 20):
            pass
