"""Array aliases of the whole tree (hal is the lowest layer that uses numpy; skind imports hal).

Every array is a numpy array of SI quantities; the alias names only the dtype.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
Int8Array = NDArray[np.int8]
BoolArray = NDArray[np.bool_]

__all__ = ["BoolArray", "FloatArray", "Int8Array", "IntArray"]
