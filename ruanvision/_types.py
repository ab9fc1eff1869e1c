"""Array aliases for annotations. Shapes, units and frames are in each docstring;
dtypes are float64 unless said, left open here because OpenCV's and NumPy's
stubs widen them at every call."""

from typing import Any

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[Any]
Mask = NDArray[np.bool_]
