"""Spot detection: gyrocal_core::spot::detect_spots against OpenCV's threshold, connected
components and moments, on the same images (one camera of a simulated recording, exported as an
.npy stack by `peers export-images`), one image after another on one core (cv2.setNumThreads(1);
the detector is single-threaded per image, the pipeline runs images in parallel).

OpenCV's chain is given the background level and noise that gyrocal estimates on the first image
(untimed), thresholds at level + 5 noise like gyrocal's default, labels with 8-connectivity and
takes the background-subtracted intensity moments of each component of 3 pixels or more; gyrocal
runs (a) the pipeline's options: per-tile background estimate, the same threshold, a Gaussian
fit with the rig's gain, and (b) its cheapest path, a fixed background and moments, which is the
OpenCV chain's work. Accuracy: RMS distance of each tool's centroids to the simulator's true
spot pixels, matched within 2 px. The detector's throughput is compared with the single-core
memory read bandwidth measured in the same run (`peers bandwidth`).
"""

import json

import cv2
import numpy as np

from common import best_time, run_json


def opencv_detect(stack, level, noise):
    thr = level + 5.0 * noise
    h, w = stack.shape[1:]
    out = []
    for img in stack:
        _, mask = cv2.threshold(img, thr, 255, cv2.THRESH_BINARY)
        if mask.dtype != np.uint8:
            mask = mask.astype(np.uint8)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        found = []
        for i in range(1, n):
            x, y, bw, bh, area = stats[i]
            if area < 3 or x == 0 or y == 0 or x + bw == w or y + bh == h:
                continue
            roi = img[y : y + bh, x : x + bw].astype(np.float32) - np.float32(level)
            roi *= labels[y : y + bh, x : x + bw] == i
            m = cv2.moments(roi)
            if m["m00"] > 0:
                found.append([x + m["m10"] / m["m00"], y + m["m01"] / m["m00"]])
        out.append(found)
    return out


def centroid_rms(found, truth_pixels, tolerance=2.0):
    """RMS distance (px) of the true spots to their nearest centroid, over those within
    `tolerance`; and how many true spots had one."""
    d2 = []
    for spots, truth in zip(found, truth_pixels):
        if not spots:
            continue
        spots = np.asarray(spots, float)
        for t in truth:
            if t is None:
                continue
            dist = np.hypot(spots[:, 0] - t[0], spots[:, 1] - t[1])
            if dist.min() < tolerance:
                d2.append(dist.min() ** 2)
    return (float(np.sqrt(np.mean(d2))) if d2 else float("nan")), len(d2)


def run(peers, stack_path, export, truth_path, camera, repeat=3):
    cv2.setNumThreads(1)
    ours = run_json(
        [peers, "detect", stack_path, "--gain", str(export["gain_e_per_dn"]), "--repeat", str(repeat)]
    )
    bandwidth = run_json([peers, "bandwidth", "--mib", "256", "--repeat", "5"])
    stack = np.load(stack_path)
    level, noise = ours["background"]["level"], ours["background"]["noise"]
    t_cv, found_cv = best_time(lambda: opencv_detect(stack, level, noise), repeat)
    with open(truth_path) as f:
        truth = json.load(f)
    truth_pixels = [fr["pixels"].get(camera, []) for fr in truth["frames"][: len(stack)]]
    true_spots = sum(1 for t in truth_pixels for p in t if p is not None)
    n = len(stack)
    res = {
        "images": n,
        "width": ours["width"],
        "height": ours["height"],
        "bytes_per_pixel": ours["bytes_per_pixel"],
        "true_spots": true_spots,
        "bandwidth_gb_s": bandwidth["gb_per_s"],
    }
    for name, r in ours["results"].items():
        rms, matched = centroid_rms(r["centroids"], truth_pixels)
        res[name] = {
            "ms_per_image": r["ms_per_image"],
            "gb_per_s": r["gb_per_s"],
            "rms_px": rms,
            "matched": matched,
            "speed_ratio": t_cv / r["seconds"],
            "fraction_of_bandwidth": r["gb_per_s"] / bandwidth["gb_per_s"],
        }
    rms, matched = centroid_rms(found_cv, truth_pixels)
    res["opencv"] = {
        "ms_per_image": 1e3 * t_cv / n,
        "gb_per_s": stack.nbytes / t_cv / 1e9,
        "rms_px": rms,
        "matched": matched,
    }
    return res
