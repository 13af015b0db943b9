"""Input normalisation shared by the C++-backed kernels and their NumPy twins.

Every public kernel converts its arguments here exactly once: float inputs become C-contiguous float64, integer
inputs C-contiguous int64. Wrong kinds raise TypeError, wrong shapes, NaN and out-of-range values ValueError; each
message names the argument and the expected versus actual shape or value.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

__all__ = ["as_float", "as_int", "as_scalar", "shape_str", "check_finite", "check_allocation", "INT64_MAX"]

Shape = Sequence["int | str | None"]

INT64_MAX = 2**63 - 1
#: Requests above this many bytes are compared with the memory available now (as the C++ core does).
_LARGE_REQUEST = 1 << 30


def shape_str(shape: Shape) -> str:
    return "(" + ", ".join("any" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"


def _check_shape(name: str, a: np.ndarray, shape: Shape | None, ndim: "int | tuple[int, ...] | None") -> None:
    if ndim is not None:
        ndims = (ndim,) if isinstance(ndim, int) else ndim
        if a.ndim not in ndims:
            want = " or ".join(str(n) for n in ndims)
            raise ValueError(f"`{name}` must have {want} dimensions; got shape {a.shape}")
    if shape is not None:
        if a.ndim != len(shape) or any(
            s is not None and not isinstance(s, str) and s != d for s, d in zip(shape, a.shape)
        ):
            raise ValueError(f"`{name}` must have shape {shape_str(shape)}; got {a.shape}")


def _array(name: str, x: object) -> np.ndarray:
    if isinstance(x, (str, bytes)):
        raise TypeError(f"`{name}` must be an array of numbers; got {type(x).__name__}")
    try:
        a = np.asarray(x)
    except Exception as exc:  # ragged lists and the like
        raise TypeError(f"`{name}` could not be read as an array: {exc}") from None
    return a


def as_float(
    name: str, x: object, shape: Shape | None = None, ndim: "int | tuple[int, ...] | None" = None, finite: bool = True
) -> np.ndarray:
    """float64, C-contiguous; integers and floats of any width are accepted, bools and others are not."""
    a = _array(name, x)
    if a.dtype.kind not in "fiu":
        raise TypeError(f"`{name}` must hold real numbers (float or int dtype); got dtype {a.dtype}")
    _check_shape(name, a, shape, ndim)
    a = np.ascontiguousarray(a, dtype=np.float64)
    if finite:
        check_finite(name, a)
    return a


def as_int(name: str, x: object, shape: Shape | None = None, ndim: "int | tuple[int, ...] | None" = None) -> np.ndarray:
    """int64, C-contiguous; only integer dtypes are accepted (a float array of ids is a mistake, not a cast)."""
    a = _array(name, x)
    if a.dtype.kind not in "iu" and not (a.size == 0 and a.dtype.kind == "f"):
        raise TypeError(f"`{name}` must hold integers; got dtype {a.dtype}")
    _check_shape(name, a, shape, ndim)
    if a.dtype.kind == "u" and a.size and a.max() > np.iinfo(np.int64).max:
        raise ValueError(f"`{name}` has values too large for int64")
    return np.ascontiguousarray(a, dtype=np.int64)


def check_finite(name: str, a: np.ndarray) -> None:
    # min and max propagate NaN and see infinities: two allocation-free passes; locate only on failure.
    if a.size and not (np.isfinite(a.min()) and np.isfinite(a.max())):
        bad = np.argwhere(~np.isfinite(a))[0]
        where = int(bad[0]) if a.ndim == 1 else tuple(int(i) for i in bad)
        raise ValueError(f"`{name}` has a non-finite value ({a[tuple(bad)]}) at index {where}")


def as_scalar(
    name: str,
    x: object,
    positive: bool = False,
    integer: bool = False,
    minimum: "float | None" = None,
    finite: bool = True,
) -> "int | float":
    """A Python int (``integer``, within int64) or float. ``finite=False`` only converts (NaN and infinities pass):
    for values the C++ core checks itself."""
    if isinstance(x, (bool, np.bool_)) or not isinstance(x, (int, float, np.integer, np.floating)):
        raise TypeError(f"`{name}` must be a number; got {type(x).__name__}")
    if integer:
        if isinstance(x, (float, np.floating)) and not float(x).is_integer():
            raise TypeError(f"`{name}` must be an integer; got {x}")
        v = int(x)
        if not -INT64_MAX - 1 <= v <= INT64_MAX:  # the C++ core takes int64
            raise ValueError(f"`{name}` must be within int64 [-2**63, 2**63 - 1]; got {v}")
    else:
        v = float(x)
        if not finite:
            return v
        if not np.isfinite(v):
            raise ValueError(f"`{name}` must be finite; got {v}")
    if positive and not v > 0:
        raise ValueError(f"`{name}` must be > 0; got {v}")
    if minimum is not None and v < minimum:
        raise ValueError(f"`{name}` must be >= {minimum}; got {v}")
    return v


def _available_memory() -> int:
    """Bytes of memory available now: Linux MemAvailable, else physical memory, else 0 (unknown)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        import os

        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGESIZE")
    except (AttributeError, ValueError, OSError):
        return 0


def check_allocation(name: str, count: int, itemsize: int) -> None:
    """MemoryError naming ``name`` when ``count`` entries of ``itemsize`` bytes exceed the address space (2**63 - 1
    bytes) or, for requests above 1 GiB, the memory available now: the same rule as pip::require_allocatable."""
    count = int(count)
    nbytes = count * int(itemsize)
    if count < 0:
        raise OverflowError(f"{name}: negative size {count}")
    if nbytes > INT64_MAX:
        raise MemoryError(f"{name}: {count} entries of {itemsize} bytes overflow the address space")
    if nbytes > _LARGE_REQUEST:
        avail = _available_memory()
        if avail and nbytes > avail:
            raise MemoryError(f"{name}: {count} entries ({nbytes} bytes) exceed the {avail} bytes of memory available")
