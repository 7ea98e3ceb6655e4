"""Pure geometry and optimisation for wand calibration.

No file I/O, no rerun, no images: float64 arrays in, frozen types and arrays out.
"""

from calib.errors import CalibrationError

__all__ = ["CalibrationError"]
