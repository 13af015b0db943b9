"""pip_native: planning-informed trajectory prediction (PiP, ECCV 2020) with a C++ core.

The C++ kernels live in :mod:`pip_native.kernels`; their slow, obvious NumPy twins, used by the parity tests and
the benchmarks, in :mod:`pip_native.reference`.
"""

from importlib.metadata import PackageNotFoundError, version as _version

from . import _core, kernels, reference

try:
    __version__ = _version("pip_native")
except PackageNotFoundError:  # pragma: no cover - running from an unusual layout
    __version__ = _core.__version__

__all__ = ["__version__", "kernels", "reference"]
