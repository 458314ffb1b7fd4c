"""Triangulation: gyrocal.triangulate against OpenCV's undistortPoints + triangulatePoints.

100 000 spots on a screen-sized patch seen by two calibrated Tsai cameras (with radial
distortion), 0.1 px of noise on every pixel. OpenCV gets each camera converted by
`Camera.to_opencv()` (the exact camera matrix and a Brown-Conrady fit of Tsai's distortion, whose
largest disagreement over the image is printed), undistorts each camera's pixels to normalised
coordinates and triangulates them linearly with the two [R | t] matrices, then dehomogenises.
Both are timed from the pixel arrays to the (N, 3) points, through the Python API, and their
error is measured against the true points.
"""

import cv2
import numpy as np

import gyrocal
from common import best_times


def look_at(sensor, centre, kappa1, f=16.0):
    """A Tsai camera at `centre` (mm) looking at the world origin."""
    centre = np.asarray(centre, float)
    z = -centre / np.linalg.norm(centre)
    x = np.cross([0.0, 0.0, -1.0], z)
    x /= np.linalg.norm(x)
    rotation = np.array([x, np.cross(z, x), z])
    return gyrocal.Camera(sensor, f, kappa1, 290.3, 188.7, 1.001, rotation, -rotation @ centre)


def run(n=100_000, repeat=10):
    cv2.setNumThreads(1)
    rng = np.random.default_rng(11)
    sensor = gyrocal.Sensor(576, 576, 0.023, 0.023, 576, 384)
    cams = [
        look_at(sensor, (-700.0, -2000.0, 300.0), -4e-4),
        look_at(sensor, (800.0, -2100.0, 200.0), -6e-4),
    ]
    truth = np.column_stack(
        [rng.uniform(-150, 150, n), rng.uniform(-150, 150, n), rng.uniform(-100, 100, n)]
    )
    pixels = np.stack([c.project(truth) for c in cams], axis=1)
    pixels += 0.1 * rng.standard_normal(pixels.shape)

    cvs = [c.to_opencv() for c in cams]
    projections = [np.hstack([c.rotation, c.translation.reshape(3, 1)]) for c in cams]
    views = [np.ascontiguousarray(pixels[:, i, :]).reshape(-1, 1, 2) for i in range(2)]

    def opencv():
        und = [
            cv2.undistortPoints(views[i], cvs[i]["camera_matrix"], cvs[i]["dist_coeffs"])
            .reshape(-1, 2)
            .T
            for i in range(2)
        ]
        h = cv2.triangulatePoints(projections[0], projections[1], und[0], und[1])
        return (h[:3] / h[3]).T

    def ours(method):
        return lambda: gyrocal.triangulate(cams, pixels, method=method)

    times, outputs = best_times([ours("optimal"), ours("linear"), opencv], repeat)
    results = {}
    for method, t, points in zip(("optimal", "linear"), times, outputs):
        err = points - truth
        results[method] = {
            "seconds": t,
            "ns_per_spot": 1e9 * t / n,
            "rms_error_mm": float(np.sqrt(np.mean(np.sum(err**2, axis=1)))),
        }
    t, points = times[2], outputs[2]
    err = points - truth
    results["opencv"] = {
        "seconds": t,
        "ns_per_spot": 1e9 * t / n,
        "rms_error_mm": float(np.sqrt(np.mean(np.sum(err**2, axis=1)))),
        "distortion_fit_max_error_px": max(float(c["max_error_px"]) for c in cvs),
    }
    results["spots"] = n
    results["speed_ratio_optimal"] = results["opencv"]["seconds"] / results["optimal"]["seconds"]
    results["speed_ratio_linear"] = results["opencv"]["seconds"] / results["linear"]["seconds"]
    return results
