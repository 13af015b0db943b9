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


def test_importing_the_source_tree_says_what_is_wrong(tmp_path):
    """`import pip_native` where the source tree (without the compiled core) shadows the installed package: one
    ImportError that says so and what to do, not Python's misleading "circular import"."""
    import shutil
    import subprocess
    import sys

    src = Path(pip_native.__file__).resolve().parent
    shutil.copytree(src, tmp_path / "pip_native",
                    ignore=shutil.ignore_patterns("_core*", "__pycache__", "weights"))
    run = subprocess.run([sys.executable, "-c", "import pip_native"], cwd=tmp_path, capture_output=True, text=True,
                         env={"PATH": "/usr/bin:/bin"}, timeout=120)
    assert run.returncode != 0
    last = run.stderr.strip().splitlines()[-1]
    assert last.startswith("ImportError: pip_native was imported from") and "no compiled core" in last, run.stderr
    assert "pip install ." in last and "python -P" in last
    assert "circular import" not in run.stderr
    # with the core beside it the same tree imports
    for core in src.glob("_core*"):
        shutil.copy(core, tmp_path / "pip_native")
    ok = subprocess.run([sys.executable, "-c", "import pip_native, sys; print(pip_native.__file__)"], cwd=tmp_path,
                        capture_output=True, text=True, env={"PATH": "/usr/bin:/bin"}, timeout=120)
    assert ok.returncode == 0, ok.stderr
    assert ok.stdout.strip() == str(tmp_path / "pip_native" / "__init__.py")
