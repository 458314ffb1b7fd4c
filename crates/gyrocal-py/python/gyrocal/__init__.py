"""gyrocal: calibrating gyros against an optical attitude reference.

This package exposes Tsai's camera model and its calibration, implemented in Rust
(``gyrocal-core``) and bound with NumPy in, NumPy out.

Conventions: lengths in millimetres, angles in radians, pixels with the origin at the
top-left pixel's centre (u right, v down); the camera frame has z along the optical axis,
x right and y down; ``Camera.rotation`` and ``Camera.translation`` map world to camera,
``Pc = rotation @ Pw + translation``.

Quick start::

    import numpy as np
    import gyrocal

    data = np.loadtxt("ncc_cd.dat")
    sensor = gyrocal.Sensor(576, 576, 0.023, 0.023, 576, 384)
    cam = gyrocal.calibrate_tsai(data[:, :3], data[:, 3:], sensor, centre=(258, 204))
    print(cam.f, cam.std["f"], cam.rms_px)
"""

from ._gyrocal import (
    COVARIANCE_PARAMETERS,
    Camera,
    Sensor,
    __version__,
    calibrate_tsai,
    rotation_from_euler,
)

__all__ = [
    "COVARIANCE_PARAMETERS",
    "Camera",
    "Sensor",
    "__version__",
    "calibrate_tsai",
    "rotation_from_euler",
]
