"""Gyro calibration at scale: an hour of a 1 kHz gyro against a 200 Hz attitude through
gyrocal.calibrate_gyro (no peer: the target is an absolute time, under 10 s on 2 cores).

The data is synthetic, as in docs/python.md: a smooth motion over the paper's ranges, the
attitude with 5 arcsec of noise per angle and its covariance, a tactical-grade gyro (300 ppm
scale factor, 1 mrad misalignment, a bias of a few deg/h, g-sensitivity, a 12.3 ms clock
offset, 0.05 deg/sqrt(h) angle random walk). Only the call is timed; the result is checked
against the truth (normalised squared error of the 22 parameters).
"""

import math
import os
import time

import numpy as np

import gyrocal

DEG = math.pi / 180


def euler_true(t):
    return DEG * np.stack(
        [
            18 * np.sin(0.7 * t + 0.3) + 12 * np.sin(2.3 * t + 1.1),
            12 * np.sin(1.1 * t + 0.7) + 8 * np.sin(1.8 * t + 2.0),
            15 * np.sin(0.8 * t + 1.9) + 10 * np.sin(2.6 * t + 0.4),
        ],
        axis=-1,
    )


def world_to_body(t):
    e = euler_true(t)
    return gyrocal.euler_to_matrix(e[:, 0], e[:, 1], e[:, 2])


def body_rate(t, h=1e-5):
    """[w x] = -dB/dt B^T, in blocks to bound the memory of the (N, 3, 3) arrays."""
    out = np.empty((t.size, 3))
    for s in range(0, t.size, 200_000):
        tt = t[s : s + 200_000]
        dB = (world_to_body(tt + h) - world_to_body(tt - h)) / (2 * h)
        W = -dB @ world_to_body(tt).transpose(0, 2, 1)
        out[s : s + tt.size] = np.stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]], axis=-1)
    return out


def run(seconds=3600.0, att_hz=200.0, gyro_hz=1000.0):
    rng = np.random.default_rng(3)
    misalignment = 1e-3 * np.array([[0, 1, -0.8], [-0.6, 0, 0.9], [1, -0.7, 0]])
    K = np.eye(3) + np.diag([3e-4, -3e-4, 2e-4]) + misalignment
    bias = np.radians([3.0, -2.0, 4.0]) / 3600
    G = 1e-5 * np.array([[2, -1, 0.5], [0.8, 1.5, -1.2], [-0.6, 0.9, 1.8]])
    offset = 0.0123

    sigma = 5 / 3600 * DEG
    t_att = np.arange(int(seconds * att_hz)) / att_hz
    euler = euler_true(t_att) + sigma * rng.standard_normal((t_att.size, 3))
    euler_cov = np.broadcast_to(sigma**2 * np.eye(3), (t_att.size, 3, 3)).copy()
    t_gyro = -0.5 + np.arange(int((seconds + 1.0) * gyro_hz)) / gyro_hz
    t_cam = t_gyro + offset
    f = np.empty((t_cam.size, 3))
    for s in range(0, t_cam.size, 200_000):
        f[s : s + 200_000] = 9.80665 * world_to_body(t_cam[s : s + 200_000])[:, :, 2]
    arw = 0.05 * DEG / 60  # rad/sqrt(s)
    noise = arw * math.sqrt(gyro_hz) * rng.standard_normal((t_gyro.size, 3))
    gyro = body_rate(t_cam) @ K.T + bias + f @ G.T + noise

    cpu0, t0 = time.process_time(), time.perf_counter()
    # The motion repeats itself over the hour, so the clock search is bounded as a lab bounds it
    # (its clocks agree to well within a second); unbounded, the fit refuses the ambiguity.
    cal = gyrocal.calibrate_gyro(
        t_att, euler, t_gyro, gyro, euler_cov=euler_cov, max_time_offset=1.0
    )
    wall, cpu = time.perf_counter() - t0, time.process_time() - cpu0

    truth = np.concatenate([K.ravel(), bias, G.ravel(), [offset]])
    estimate = np.concatenate([cal.K.ravel(), cal.bias, cal.G.ravel(), [cal.time_offset]])
    e = estimate - truth
    # The 22 parameters simulated, by name (the model may have more, held fixed here).
    names = list(cal.parameter_names)
    order = [f"K{i}{j}" for i in (1, 2, 3) for j in (1, 2, 3)] + ["b1", "b2", "b3"]
    order += [f"G{i}{j}" for i in (1, 2, 3) for j in (1, 2, 3)] + ["dt"]
    idx = [names.index(n) for n in order]
    cov = np.asarray(cal.covariance)[np.ix_(idx, idx)]
    nse = float(e @ np.linalg.solve(cov, e))
    return {
        "seconds_of_data": seconds,
        "gyro_samples": int(t_gyro.size),
        "attitude_samples": int(t_att.size),
        "wall_s": wall,
        "cpu_s": cpu,
        "cores": os.cpu_count(),
        "us_per_gyro_sample": 1e6 * wall / t_gyro.size,
        "nse_22": nse,
        "scale_factor_std_ppm": (1e6 * np.diag(cal.std["K"])).tolist(),
        "time_offset_error_us": 1e6 * (cal.time_offset - offset),
    }
