#!/usr/bin/env bash
# Style checks: the Python code (ruff), the C++ core (clang-format) and the compiled core's stubs.
#
#   tools/lint.sh [BIN_DIR] [python|clang|stubs|ci|all]
#
# BIN_DIR: a Python environment's bin directory holding ruff, clang-format and python with pybind11-stubgen (the
# `lint` extra: pip install -c tools/constraints.txt ".[lint]"); without it they are taken from PATH.
#   python: ruff check and ruff format --check over the package, tests, benchmarks and tools (pyproject.toml's
#           [tool.ruff]); fix with `ruff check --fix` and `ruff format`.
#   clang: clang-format --dry-run --Werror over cpp/** (.clang-format at the repository root); fix with
#          `clang-format -i $(git ls-files 'cpp/*.cpp' 'cpp/*.hpp')`.
#   stubs: regenerates pip_native/_core.pyi from the compiled core and fails if it differs: the core imported as
#          the tests import it (python -P: the installed package, or the one on PYTHONPATH, never the source tree,
#          which holds no core); the check names the core it read.
set -euo pipefail
cd "$(dirname "$0")/.."
bin="${1:-}"
what="${2:-all}"
if [[ -n "$bin" && ! -d "$bin" ]]; then
  echo "lint.sh: $bin is not a directory (give a Python environment's bin dir, or nothing to use PATH)" >&2
  exit 2
fi
tool() { if [[ -n "$bin" && -x "$bin/$1" ]]; then echo "$bin/$1"; else command -v "$1" || true; fi; }

check_clang() {
  local cf
  cf="$(tool clang-format)"
  if [[ -z "$cf" ]]; then
    echo "lint.sh: clang-format not found (pip install clang-format, then pass that env's bin dir)" >&2
    return 2
  fi
  mapfile -t files < <(git ls-files 'cpp/*.cpp' 'cpp/*.hpp' 'cpp/**/*.cpp' 'cpp/**/*.hpp' | sort -u)
  "$cf" --dry-run --Werror "${files[@]}"
  echo "clang-format: ${#files[@]} files clean"
}

check_python() {
  local rf
  rf="$(tool ruff)"
  if [[ -z "$rf" ]]; then
    echo "lint.sh: ruff not found (pip install ruff, then pass that env's bin dir)" >&2
    return 2
  fi
  "$rf" check pip_native tests benchmarks tools
  "$rf" format --check pip_native tests benchmarks tools
}

check_stubs() {
  local py tmp core
  py="$(tool python)"
  [[ -n "$py" ]] || py="$(tool python3)"
  tmp="$(mktemp -d)"
  trap 'rm -rf "$tmp"' RETURN
  core="$("$py" -P -c 'import pip_native._core as c; print(c.__file__)')"
  "$py" -P -m pybind11_stubgen pip_native._core -o "$tmp" --numpy-array-use-type-var >/dev/null
  if ! diff -u pip_native/_core.pyi "$tmp/pip_native/_core.pyi"; then
    echo "lint.sh: pip_native/_core.pyi is out of date with $core; regenerate: python -P -m pybind11_stubgen" \
      "pip_native._core -o . --numpy-array-use-type-var" >&2
    return 1
  fi
  echo "stubs: pip_native/_core.pyi matches the compiled core ($core)"
}

# ci: what tools/test.sh runs, everything (the stubs need the installed core and the pybind11 it was built with:
# tools/test.sh pins that with --build-constraint; tests/test_core_stubs.py checks names and signatures alone)
case "$what" in
  python) check_python ;;
  clang) check_clang ;;
  stubs) check_stubs ;;
  ci | all) check_python && check_clang && check_stubs ;;
  *) echo "lint.sh: unknown check '$what' (python, clang, stubs, ci or all)" >&2; exit 2 ;;
esac
