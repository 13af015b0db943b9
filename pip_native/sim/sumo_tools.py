"""Finding and running the SUMO binaries (``sumo``, ``netconvert``) headless.

Lookup order for a binary: the ``eclipse-sumo`` wheel from PyPI (the ``sumo`` Python module, whose ``SUMO_HOME`` holds
``bin/``), then ``$SUMO_HOME/bin``, then ``PATH``. The ``pip_native[sim]`` extra installs the wheel.
"""

from __future__ import annotations

import importlib
import os
import re
import shutil
import subprocess
from functools import lru_cache
from pathlib import Path

from ..errors import UserError

__all__ = ["SumoNotFoundError", "find_binary", "sumo_version", "sumo_env", "run_tool", "run_sumo", "MIN_SUMO_VERSION"]

#: first SUMO release with tabular (parquet) FCD output
MIN_SUMO_VERSION = (1, 24, 0)

INSTALL_HINT = "install the simulation extra: pip install 'pip_native[sim]'"


class SumoNotFoundError(UserError):
    """SUMO (or a recent enough SUMO) is not installed."""


def _sumo_home_from_wheel() -> "Path | None":
    try:
        mod = importlib.import_module("sumo")
    except ImportError:
        return None
    home = getattr(mod, "SUMO_HOME", None)
    return Path(home) if home else None


def _candidates(name: str) -> list:
    out = []
    home = _sumo_home_from_wheel()
    if home is not None:
        out.append(home / "bin" / name)
    if os.environ.get("SUMO_HOME"):
        out.append(Path(os.environ["SUMO_HOME"]) / "bin" / name)
    which = shutil.which(name)
    if which:
        out.append(Path(which))
    return out


def find_binary(name: str) -> Path:
    """Path of the SUMO tool ``name`` ("sumo", "netconvert"); raises :class:`SumoNotFoundError` if there is none."""
    for path in _candidates(name):
        if path.is_file() and os.access(path, os.X_OK):
            return path
    raise SumoNotFoundError(
        f"SUMO's `{name}` binary was not found (looked in the eclipse-sumo package, "
        f"$SUMO_HOME/bin and PATH); {INSTALL_HINT}"
    )


def sumo_env(binary: Path) -> dict:
    """Environment for running a SUMO binary: SUMO_HOME pointing at its installation (for its data files)."""
    env = dict(os.environ)
    home = binary.resolve().parent.parent
    if (home / "data").is_dir():
        env["SUMO_HOME"] = str(home)
    return env


@lru_cache(maxsize=None)
def _version_of(binary: str) -> tuple:
    out = subprocess.run(
        [binary, "--version"], capture_output=True, text=True, env=sumo_env(Path(binary)), check=False
    ).stdout
    m = re.search(r"Version v?(\d+)[._](\d+)[._](\d+)", out) or re.search(r"sumo (\d+)\.(\d+)\.(\d+)", out)
    if not m:
        raise SumoNotFoundError(
            f"cannot tell the version of {binary} (its --version said {out[:200]!r}); {INSTALL_HINT}"
        )
    features = re.search(r"Build features:(.*)", out)
    return tuple(int(g) for g in m.groups()), (features.group(1).split() if features else [])


def sumo_version(binary: "Path | None" = None) -> str:
    """Version of the ``sumo`` binary, e.g. "1.28.0"; raises if it is older than :data:`MIN_SUMO_VERSION` or was
    built without parquet output."""
    binary = binary or find_binary("sumo")
    version, features = _version_of(str(binary))
    text = ".".join(map(str, version))
    if version < MIN_SUMO_VERSION:
        need = ".".join(map(str, MIN_SUMO_VERSION))
        raise SumoNotFoundError(
            f"SUMO {text} at {binary} is too old: columnar FCD output needs SUMO >= {need}; {INSTALL_HINT}"
        )
    if features and "Parquet" not in features:
        raise SumoNotFoundError(f"SUMO {text} at {binary} was built without Parquet output; {INSTALL_HINT}")
    return text


def run_tool(binary: Path, args: list, log: Path, cwd: Path) -> None:
    """Run a SUMO tool to completion, its console output in ``log``; failure raises RuntimeError with the log's end."""
    with open(log, "wb") as fh:
        rc = subprocess.call(
            [str(binary), *map(str, args)], stdout=fh, stderr=subprocess.STDOUT, cwd=cwd, env=sumo_env(binary)
        )
    if rc != 0:
        raise RuntimeError(f"{binary.name} failed (exit status {rc}); the end of {log}:\n{_tail(log)}")


_STEP = re.compile(rb"Step #(\d+(?:\.\d+)?)")


def run_sumo(binary: Path, args: list, log: Path, cwd: Path, on_time=None) -> None:
    """Run ``sumo`` headless; ``on_time(t)`` is called with the simulated time [s] as SUMO reports its steps."""
    cmd = [str(binary), *map(str, args)]
    # sumo writes its step log without flushing; unbuffer its stdout where coreutils' stdbuf exists, so the
    # progress is live (elsewhere it arrives at the end)
    stdbuf = shutil.which("stdbuf") if on_time is not None else None
    if stdbuf:
        cmd = [stdbuf, "-o0", *cmd]
    with open(log, "wb") as err:
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, cwd=cwd, env=sumo_env(binary))
        try:
            tail, last = b"", -1.0
            while True:
                chunk = proc.stdout.read1(65536)
                if not chunk:
                    break
                tail = tail[-64:] + chunk
                if on_time is not None:
                    for step in _STEP.findall(tail):
                        t = float(step)
                        if t > last:
                            last = t
                            on_time(t)
            rc = proc.wait()
        except BaseException:
            proc.kill()
            proc.wait()
            raise
    if rc != 0:
        raise RuntimeError(f"sumo failed (exit status {rc}); the end of {log}:\n{_tail(log)}")


def _tail(path: Path, n: int = 2000) -> str:
    try:
        return path.read_bytes()[-n:].decode(errors="replace")
    except OSError:
        return "(no log)"
