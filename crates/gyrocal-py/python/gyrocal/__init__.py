"""gyrocal: calibrating gyros against an optical attitude reference.

This package exposes Tsai's camera model and its calibration, the triangulation of laser spots
(``triangulate``), the model's attitude from the four spots (``attitude``, with the Euler
angles and quaternions of the paper's eq. (2)) and the gyro's calibration against that attitude
(``calibrate_gyro``, returning a ``GyroCalibration``), implemented in Rust (``gyrocal-core``)
and bound with NumPy in, NumPy out. See docs/python.md for a walk-through.

Conventions: lengths in millimetres, angles in radians, pixels with the origin at the
top-left pixel's centre (u right, v down); the camera frame has z along the optical axis,
x right and y down; ``Camera.rotation`` and ``Camera.translation`` map world to camera,
``Pc = rotation @ Pw + translation``. ``euler_to_matrix`` gives the world-to-body matrix B of
eq. (2); quaternions are [w, x, y, z] and represent B. The scipy Rotation of the body-to-world
orientation is ``Rotation.from_matrix(gyrocal.euler_to_matrix(yaw, pitch, roll).T)``.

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
    GyroCalibration,
    Sensor,
    __version__,
    attitude,
    calibrate_gyro,
    calibrate_tsai,
    euler_to_matrix,
    euler_to_quaternion,
    matrix_to_euler,
    quaternion_to_euler,
    rotation_from_euler,
    triangulate,
)

__all__ = [
    "COVARIANCE_PARAMETERS",
    "Camera",
    "GyroCalibration",
    "Sensor",
    "__version__",
    "attitude",
    "calibrate_gyro",
    "calibrate_tsai",
    "euler_to_matrix",
    "euler_to_quaternion",
    "matrix_to_euler",
    "quaternion_to_euler",
    "rotation_from_euler",
    "triangulate",
]
