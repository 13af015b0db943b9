#!/usr/bin/env bash
# The whole test suite from a clean clone: a virtual environment in .venv, the package built and installed with
# its test and simulation extras (torch pinned by tools/constraints.txt), pytest, then the same suite against an
# ASan + UBSan build (tools/sanitize.sh).
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -c tools/constraints.txt ".[test,sim]"
# -P keeps the source tree off sys.path, so the tests import the installed package with its compiled core.
.venv/bin/python -P -m pytest tests
tools/sanitize.sh .venv/bin/python
