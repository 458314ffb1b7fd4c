"""Camera calibration: gyrocal.calibrate_tsai against OpenCV's calibrateCamera.

OpenCV is run as a non-planar target requires: one view, an intrinsic guess
(CALIB_USE_INTRINSIC_GUESS), k1 the only distortion term (k2, k3 fixed at 0, no tangential
terms), fx and fy free (Tsai's sx). Its guess is generous: the focal length of gyrocal's result
and the same starting image centre that gyrocal gets, whereas gyrocal starts from nothing but
that centre (Tsai's linear stage finds the rest). Both RMS values are computed here the same
way, sqrt(mean(du^2 + dv^2)) over the points, from each tool's own projection of the points.
"""

import math

import cv2
import numpy as np

import gyrocal
from common import best_times

STAR_I = (576, 576, 0.023, 0.023, 576, 384)  # ncx, nfx, dx, dy (mm), width, height (px)


def look_at(centre, target, up=(0.0, 0.0, 1.0)):
    """World-to-camera rotation of a camera at `centre` looking at `target`, image y down."""
    z = np.asarray(target, float) - centre
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    return np.array([x, np.cross(z, x), z])


def synthetic(seed):
    """A Willson-like target (three 10 x 10 grids, 20 mm pitch, 20 mm apart: 300 points) seen
    obliquely by a random Tsai camera, with 0.1 px of Gaussian noise on the pixels."""
    rng = np.random.default_rng(seed)
    sensor = gyrocal.Sensor(*STAR_I)
    g = np.arange(10) * 20.0
    world = np.array([[x, y, z] for z in (0.0, 20.0, 40.0) for x in g for y in g])
    target = world.mean(axis=0)
    dist = rng.uniform(700, 1500)
    tilt, az = rng.uniform(0.15, 0.6), rng.uniform(0, 2 * math.pi)
    eye = target + dist * np.array(
        [math.sin(tilt) * math.cos(az), math.sin(tilt) * math.sin(az), math.cos(tilt)]
    )
    rotation = look_at(eye, target, up=(rng.uniform(-1, 1), 1.0, 0.0))
    f = dist * 220 * 0.023 / 200 * rng.uniform(0.9, 1.1)
    cam = gyrocal.Camera(
        sensor,
        f,
        rng.uniform(-8e-4, 2e-4),
        288 + rng.uniform(-15, 15),
        192 + rng.uniform(-15, 15),
        rng.uniform(0.99, 1.01),
        rotation,
        -rotation @ eye,
    )
    image = cam.project(world) + 0.1 * rng.standard_normal((len(world), 2))
    return world, image, sensor, (288.0, 192.0)


def willson():
    data = np.loadtxt("tests/data/willson-tsai/ncc_cd.dat")
    return data[:, :3], data[:, 3:], gyrocal.Sensor(*STAR_I), (258.0, 204.0)


def rms(residuals):
    return float(np.sqrt(np.mean(np.sum(np.square(residuals), axis=1))))


def one(name, world, image, sensor, centre, repeat):
    def ours():
        return gyrocal.calibrate_tsai(world, image, sensor, centre=centre)

    # OpenCV's guess takes gyrocal's focal length (below): from a first, untimed call.
    cam = ours()
    fx = cam.f * cam.sx / sensor.dpx
    fy = cam.f / sensor.dpy
    guess = np.array([[fx, 0, centre[0]], [0, fy, centre[1]], [0, 0, 1]], dtype=np.float64)
    obj = [world.astype(np.float32)]
    img = [image.astype(np.float32)]
    size = (sensor.width, sensor.height)
    flags = (
        cv2.CALIB_USE_INTRINSIC_GUESS
        | cv2.CALIB_FIX_K2
        | cv2.CALIB_FIX_K3
        | cv2.CALIB_ZERO_TANGENT_DIST
    )

    def opencv():
        return cv2.calibrateCamera(obj, img, size, guess.copy(), np.zeros(5), flags=flags)

    (t_ours, t_cv), (cam, (_, K, dist, rvecs, tvecs)) = best_times([ours, opencv], repeat)
    ours_rms = rms(cam.project(world) - image)
    proj, _ = cv2.projectPoints(np.ascontiguousarray(world).reshape(-1, 1, 3), rvecs[0], tvecs[0], K, dist)
    cv_rms = rms(proj.reshape(-1, 2) - image)
    return {
        "data": name,
        "points": len(world),
        "ours_ms": 1e3 * t_ours,
        "opencv_ms": 1e3 * t_cv,
        "speed_ratio": t_cv / t_ours,
        "ours_rms_px": ours_rms,
        "opencv_rms_px": cv_rms,
    }


def run(repeat=20, seeds=5):
    cv2.setNumThreads(1)
    rows = [one("Willson ncc_cd.dat", *willson(), repeat)]
    for s in range(seeds):
        rows.append(one(f"synthetic seed {s}", *synthetic(s), repeat))
    return {"rows": rows}
