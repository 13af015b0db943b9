#!/usr/bin/env bash
# The whole test suite from a clean clone: a virtual environment in .venv, the package built and installed with
# its test, simulation and lint extras (versions pinned by tools/constraints.txt, the build's pybind11 too), pytest,
# the style checks (tools/lint.sh ci: ruff, clang-format, and pip_native/_core.pyi against a stub generated from
# the installed core), then the same suite against an ASan + UBSan build (tools/sanitize.sh).
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -c tools/constraints.txt --build-constraint tools/constraints.txt ".[test,sim,lint]"
# -P keeps the source tree off sys.path, so the tests import the installed package with its compiled core.
.venv/bin/python -P -m pytest tests
tools/cross_aarch64.sh .venv/bin/python  # pip_core + C++ driver: aarch64 under qemu, native default and PIP_PORTABLE
tools/lint.sh .venv/bin ci
tools/sanitize.sh .venv/bin/python
