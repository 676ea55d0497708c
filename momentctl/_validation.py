"""Argument checks with messages that name the argument and the allowed range."""

from __future__ import annotations

import numbers
import os
from typing import Any

import numpy as np

MAX_ORDER = 12
"""Largest moment order accepted anywhere.

Raw moments of order 12 of patterns at distance ~3 from the origin reach 3**12 ~ 5e5, and the
RKHS weights 1/(k1! k2!) fall to 1/12! ~ 2e-9; past this the weighted error is dominated by
round-off of the large raw moments, so higher orders give no information."""


def check_order(order: Any, name: str = "order") -> int:
    if isinstance(order, bool) or not isinstance(order, numbers.Integral):
        raise TypeError(f"{name} must be an integer in [1, {MAX_ORDER}], got {type(order).__name__}")
    order = int(order)
    if not 1 <= order <= MAX_ORDER:
        raise ValueError(f"{name} must be an integer in [1, {MAX_ORDER}], got {order}")
    return order


def check_positive_int(value: Any, name: str, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name} must be an integer >= {minimum}, got {type(value).__name__}")
    if int(value) < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value}")
    return int(value)


def check_positive(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a positive finite number, got {type(value).__name__}")
    value = float(value)
    if not np.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be a positive finite number, got {value}")
    return value


def check_finite_array(
    a: Any, name: str, shape_tail: tuple[int, ...] | None = None, ndim: int | None = None
) -> np.ndarray:
    """Return ``a`` as a float array, checking finiteness and (optionally) trailing shape."""
    try:
        arr = np.asarray(a, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be a numeric array, got {type(a).__name__}") from exc
    if ndim is not None and arr.ndim != ndim:
        raise ValueError(f"{name} must have {ndim} dimensions, got shape {arr.shape}")
    if shape_tail is not None:
        tail = arr.shape[arr.ndim - len(shape_tail) :] if arr.ndim >= len(shape_tail) else None
        if tail != tuple(shape_tail):
            raise ValueError(f"{name} must have trailing shape {tuple(shape_tail)}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must contain only finite values (found NaN or inf)")
    return arr


def check_point(p: Any, name: str) -> np.ndarray:
    return check_finite_array(p, name, shape_tail=(2,), ndim=1)


# Command-line option checks: shared by the CLI's parser and the workflow handlers it calls.
class CLIError(Exception):
    """A user-facing error: printed as one line, exit status 2."""


def check_seed(value, name: str = "--seed") -> int:
    """numpy generators need seeds >= 0: refuse others naming the option, before any work."""
    if value is not None and value < 0:
        raise CLIError(f"{name} must be an integer >= 0, got {value}")
    return value


def check_count(value, name: str, minimum: int = 1):
    """An integer option (``None``: its default) must be >= ``minimum``."""
    if value is not None and value < minimum:
        raise CLIError(f"{name} must be an integer >= {minimum}, got {value}")
    return value


def check_memory(n_bytes: float, what: str) -> None:
    """Refuse a size whose arrays cannot fit in this machine's memory, before allocating them."""
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):  # not available on this platform
        return
    if n_bytes > 0.5 * total:
        raise CLIError(
            f"{what} needs about {n_bytes / 2**30:.3g} GiB of memory, more than half of this "
            f"machine's {total / 2**30:.3g} GiB; use a smaller value"
        )
