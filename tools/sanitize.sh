#!/usr/bin/env bash
# Builds pip_native with AddressSanitizer + UndefinedBehaviorSanitizer (CMake option PIP_SANITIZE) and runs the
# whole test suite against that build. Any sanitizer report aborts the run (-fno-sanitize-recover), so a clean
# exit means a clean suite.
#
#   tools/sanitize.sh [PYTHON]     PYTHON: an interpreter with the test dependencies (default .venv/bin/python)
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${1:-.venv/bin/python}
"$PY" -c "import pytest, hypothesis, shapely, scipy" || { echo "sanitize.sh: $PY lacks the test dependencies; run: pip install '.[test]'" >&2; exit 2; }

out=build/asan
rm -rf "$out/wheel" "$out/site"
PIP_SANITIZE=ON "$PY" -m pip wheel . --no-deps -q -w "$out/wheel" \
  --config-settings=build-dir="$out/cmake" --config-settings=cmake.build-type=RelWithDebInfo
"$PY" -m pip install -q --no-deps --target "$out/site" "$out"/wheel/*.whl

CXX=${CXX:-c++}
asan=$("$CXX" -print-file-name=libasan.so)
ubsan=$("$CXX" -print-file-name=libubsan.so)
[ -f "$asan" ] && [ -f "$ubsan" ] || { echo "sanitize.sh: sanitizer runtimes not found ($asan, $ubsan)" >&2; exit 2; }

# The sanitized package shadows the installed one (-P: the source tree is not on sys.path); CPython's own
# allocations at exit are not leaks of ours. tests/ includes tests/hostile/ (the kernel fuzz of issue #12: huge
# declared arrays, extreme integers and floats into every kernel); allocator_may_return_null makes an impossible
# allocation fail as it does without ASan (NULL -> MemoryError) instead of aborting the run. test_sim.py is left out: it runs the SUMO binaries (which would inherit
# the preloaded sanitizer runtime) and none of our C++.
PYTHONPATH="$PWD/$out/site" LD_PRELOAD="$asan:$ubsan" \
ASAN_OPTIONS=detect_leaks=0:abort_on_error=1:strict_string_checks=1:allocator_may_return_null=1 \
UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1 \
  "$PY" -P -m pytest -q -p no:cacheprovider "$PWD/tests" --ignore="$PWD/tests/test_sim.py" \
  --sanitized-build "$PWD/$out/site"
echo "sanitize.sh: the test suite ran clean under ASan + UBSan"
