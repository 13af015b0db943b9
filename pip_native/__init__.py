"""pip_native: planning-informed trajectory prediction (PiP, ECCV 2020) with a C++ core.

The C++ kernels live in :mod:`pip_native.kernels`; their slow, obvious NumPy twins, used by the parity tests and
the benchmarks, in :mod:`pip_native.reference`. Shipped pretrained predictors: :func:`load_pretrained` (see
:mod:`pip_native.pretrained`; imported on first use, so that ``import pip_native`` does not import torch).
"""

from importlib.metadata import PackageNotFoundError, version as _version

from . import _core, kernels, reference

try:
    __version__ = _version("pip_native")
except PackageNotFoundError:  # pragma: no cover - running from an unusual layout
    __version__ = _core.__version__

__all__ = ["__version__", "kernels", "reference", "pretrained", "load_pretrained"]


def __getattr__(name):
    # torch-backed parts are imported when first asked for: `import pip_native` stays fast
    if name in ("pretrained", "load_pretrained"):
        from importlib import import_module

        pretrained = import_module(".pretrained", __name__)   # (`from . import` would ask this function again)
        return pretrained if name == "pretrained" else pretrained.load
    raise AttributeError(f"module 'pip_native' has no attribute {name!r}")
