# Type stubs of the gyrocal package: everything is re-exported from the native module
# gyrocal._gyrocal, whose stubs (_gyrocal.pyi) carry the signatures and docstrings.
from ._gyrocal import COVARIANCE_PARAMETERS as COVARIANCE_PARAMETERS
from ._gyrocal import Attitude as Attitude
from ._gyrocal import Camera as Camera
from ._gyrocal import GyroCalibration as GyroCalibration
from ._gyrocal import RecordingArrays as RecordingArrays
from ._gyrocal import RunResult as RunResult
from ._gyrocal import Sensor as Sensor
from ._gyrocal import __version__ as __version__
from ._gyrocal import attitude as attitude
from ._gyrocal import calibrate_gyro as calibrate_gyro
from ._gyrocal import calibrate_tsai as calibrate_tsai
from ._gyrocal import euler_to_matrix as euler_to_matrix
from ._gyrocal import euler_to_quaternion as euler_to_quaternion
from ._gyrocal import euler_to_scipy as euler_to_scipy
from ._gyrocal import euler_to_scipy_quat as euler_to_scipy_quat
from ._gyrocal import matrix_to_euler as matrix_to_euler
from ._gyrocal import quaternion_to_euler as quaternion_to_euler
from ._gyrocal import read_recording as read_recording
from ._gyrocal import rotation_from_euler as rotation_from_euler
from ._gyrocal import run as run
from ._gyrocal import scipy_to_euler as scipy_to_euler
from ._gyrocal import simulate as simulate
from ._gyrocal import triangulate as triangulate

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
