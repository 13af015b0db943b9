"""pip_native: planning-informed trajectory prediction (PiP, ECCV 2020) with a C++ core.

The C++ kernels live in :mod:`pip_native.kernels`; their slow, obvious NumPy twins, used by the parity tests and
the benchmarks, in :mod:`pip_native.reference`. Shipped pretrained predictors: :func:`load_pretrained` (see
:mod:`pip_native.pretrained`; imported on first use, so that ``import pip_native`` does not import torch).
"""

from importlib.metadata import PackageNotFoundError
from importlib.metadata import version as _version


def _missing_core(exc: ImportError) -> ImportError:
    """The error of an import that found pip_native without its compiled core: most often Python run inside the
    project's source tree, whose ``pip_native/`` shadows the installed package (and Python then calls the missing
    ``_core`` a circular import)."""
    import importlib.machinery
    from pathlib import Path

    here = Path(__file__).resolve().parent
    if any(any(here.glob(f"_core*{suffix}")) for suffix in importlib.machinery.EXTENSION_SUFFIXES):
        return exc  # the core is there but does not load: its own error says why
    return ImportError(
        f"pip_native was imported from {here}, which has no compiled core (pip_native._core): this is the source "
        f"tree, not an installed package. Install it (pip install . from {here.parent}, or pip install -e . to "
        f"develop), then run Python outside the source tree, or with `python -P` (which keeps the current "
        f"directory off sys.path) so that the source tree does not shadow the installed package"
    )


try:
    from . import _core
except ImportError as _exc:
    raise _missing_core(_exc) from None
from . import kernels, reference  # noqa: E402 (after the core, whose absence the block above explains)

try:
    __version__ = _version("pip_native")
except PackageNotFoundError:  # pragma: no cover - running from an unusual layout
    __version__ = _core.__version__

__all__ = ["__version__", "kernels", "reference", "pretrained", "load_pretrained"]


def __getattr__(name):
    # torch-backed parts are imported when first asked for: `import pip_native` stays fast
    if name in ("pretrained", "load_pretrained"):
        from importlib import import_module

        pretrained = import_module(".pretrained", __name__)  # (`from . import` would ask this function again)
        return pretrained if name == "pretrained" else pretrained.load
    raise AttributeError(f"module 'pip_native' has no attribute {name!r}")
