import re
import tomllib
from pathlib import Path

import pip_native
from pip_native import _core, kernels, reference

ROOT = Path(__file__).resolve().parents[1]


def test_version_matches_pyproject():
    version = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    assert pip_native.__version__ == version
    assert _core.__version__ == version


def test_every_kernel_has_a_numpy_twin():
    functions = [n for n in kernels.__all__ if callable(getattr(kernels, n)) and re.match(r"^[a-z]", n)]
    assert functions, "no kernels exported"
    for name in functions:
        assert callable(getattr(reference, name, None)), f"kernel {name} has no NumPy twin"
        assert getattr(kernels, name).__doc__, f"kernel {name} has no docstring"
