"""gyrocal: calibrating gyros against an optical attitude reference.

Two high-speed camera pairs watch the four laser spots that two beams fixed to a model draw on
two screens; from the images gyrocal calibrates the cameras (Tsai's method), triangulates the
spots, computes the model's attitude and fits the gyro's error model against it. Everything is
implemented in Rust (gyrocal-core, gyrocal-io, gyrocal-sim) and bound with NumPy in, NumPy out.

From a recording to a gyro calibration::

    import gyrocal

    sim = gyrocal.simulate("run.mcap", duration=4.0, gyro="tactical", bin=4)  # or a real recording
    rec = gyrocal.read_recording("run.mcap", rig=sim["rig"])       # NumPy arrays per frame and sample
    cal = gyrocal.calibrate_gyro(rec["t"], rec["euler"], rec["gyro_t"], rec["gyro"],
                                 euler_cov=rec["euler_cov"])
    print(cal.K, cal.bias, cal.time_offset, cal.std["K"])

The functions and classes:

- Recordings: ``read_recording`` (a recording of the rig or an attitude result as arrays:
  stamps, spots, attitude with covariance, gyro samples, in a ``RecordingArrays``, a dict with
  ``to_dataframe()``), ``simulate`` (the simulator: writes a recording and its rig, returns the
  truth).
- Cameras: ``Sensor``, ``Camera`` (Tsai's model; OpenCV and ROS conversions; camera files with
  ``Camera.load`` and ``save``), ``calibrate_tsai``, ``rotation_from_euler``,
  ``COVARIANCE_PARAMETERS``.
- Spots and attitude: ``triangulate``, ``attitude``, ``Attitude`` (a series of attitudes),
  ``euler_to_matrix``, ``matrix_to_euler``, ``euler_to_quaternion``, ``quaternion_to_euler``,
  and for scipy ``euler_to_scipy``, ``euler_to_scipy_quat``, ``scipy_to_euler``.
- Gyro: ``calibrate_gyro`` returning a ``GyroCalibration``; ``GyroCalibration.load`` reads a
  ``gyro.json`` written by ``gyrocal run`` or ``gyrocal calibrate-gyro``.
- The whole chain: ``run`` (cameras from the marker sequence, the rig's self-calibration, the
  attitude, the gyro and the optical reference's uncertainty budget, as ``gyrocal run``)
  returning a ``RunResult``; its ``GyroCalibration`` carries ``std_reference``, ``std_total``,
  ``budget``, ``budget_sources`` and ``exact_sources``.

- Dask clusters: the submodule ``gyrocal.distributed`` (many recordings: ``Job``, ``run_many``,
  ``write_table``, ``repeatability``; one recording split by time: ``attitude_by_time``,
  ``calibrate_by_time``; Dask optional, ``pip install "gyrocal[dask]"``).

Results (``Camera``, ``Attitude``, ``GyroCalibration``) serialise with ``to_dict()`` /
``from_dict()`` (built-ins, json.dumps works) and pickle. Invalid input raises ValueError naming
the argument (and the likely unit, for times in ms or ns and angles in degrees); long calls
(``simulate``, ``read_recording``, ``calibrate_gyro``, ``run``) release the GIL, stop on Ctrl-C with
KeyboardInterrupt and take a ``progress`` callback (or ``progress=True`` for a tqdm bar); a
panic in Rust raises an exception. ``to_dataframe()`` gives pandas tables (pandas is optional).
See docs/python.md in gyrocal's source repository for a walk-through.

Conventions: lengths in millimetres, angles in radians, times in seconds (stamps in
nanoseconds), pixels with the origin at the top-left pixel's centre (u right, v down); the
camera frame has z along the optical axis, x right and y down; ``Camera.rotation`` and
``Camera.translation`` map world to camera, ``Pc = rotation @ Pw + translation``. World frame:
z up, x from screen 1 towards screen 2, y forward. ``euler_to_matrix`` gives the world-to-body
matrix B of the paper's eq. (2); gyrocal's quaternions are [w, x, y, z] (scalar first) and
represent B. scipy's are [x, y, z, w] (scalar last) and gyrocal hands scipy the body-to-world
orientation B^T: ``euler_to_scipy(yaw, pitch, roll)`` is
``Rotation.from_quat(euler_to_scipy_quat(yaw, pitch, roll))``, whose ``as_matrix()`` is B^T.
scipy is optional (imported when used).
"""

from ._gyrocal import (
    COVARIANCE_PARAMETERS,
    Attitude,
    Camera,
    GyroCalibration,
    RecordingArrays,
    RunResult,
    Sensor,
    __version__,
    attitude,
    calibrate_gyro,
    calibrate_tsai,
    euler_to_matrix,
    euler_to_quaternion,
    euler_to_scipy,
    euler_to_scipy_quat,
    matrix_to_euler,
    quaternion_to_euler,
    read_recording,
    rotation_from_euler,
    run,
    scipy_to_euler,
    simulate,
    triangulate,
)

__all__ = [
    "COVARIANCE_PARAMETERS",
    "Attitude",
    "Camera",
    "GyroCalibration",
    "RecordingArrays",
    "RunResult",
    "Sensor",
    "__version__",
    "attitude",
    "calibrate_gyro",
    "calibrate_tsai",
    "euler_to_matrix",
    "euler_to_quaternion",
    "euler_to_scipy",
    "euler_to_scipy_quat",
    "matrix_to_euler",
    "quaternion_to_euler",
    "read_recording",
    "rotation_from_euler",
    "run",
    "scipy_to_euler",
    "simulate",
    "triangulate",
]
