# Type stubs of the gyrocal package: everything is re-exported from the native module
# gyrocal._gyrocal, whose stubs (_gyrocal.pyi) carry the signatures and docstrings.
from ._gyrocal import COVARIANCE_PARAMETERS as COVARIANCE_PARAMETERS
from ._gyrocal import Camera as Camera
from ._gyrocal import Sensor as Sensor
from ._gyrocal import __version__ as __version__
from ._gyrocal import calibrate_tsai as calibrate_tsai
from ._gyrocal import rotation_from_euler as rotation_from_euler

__all__ = [
    "COVARIANCE_PARAMETERS",
    "Camera",
    "Sensor",
    "__version__",
    "calibrate_tsai",
    "rotation_from_euler",
]
