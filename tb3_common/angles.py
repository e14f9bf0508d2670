"""The angle wrap used by every package: an angle (or an array of them) into [−π, π)."""

from __future__ import annotations

import math
from typing import Any, overload

import numpy as np

__all__ = ["wrap_angle"]


@overload
def wrap_angle(a: float) -> float: ...


@overload
def wrap_angle(a: np.ndarray) -> np.ndarray: ...


@overload
def wrap_angle(a: Any) -> Any: ...


def wrap_angle(a: Any) -> Any:
    """``a`` wrapped into [−π, π): a float stays a float, anything else becomes a numpy array.

    An angle already in range comes back unchanged, bit for bit (``a − 2π·k`` with k = 0), so a
    wrapped value can be wrapped again or sent on without drifting. For the other end of the
    interval, (−π, π], use ``-wrap_angle(-a)``.
    """
    if isinstance(a, float | int):
        return a - math.tau * ((a + math.pi) // math.tau)
    a = np.asarray(a)
    return a - (2.0 * np.pi) * np.floor((a + np.pi) / (2.0 * np.pi))
