"""pip_native/_core.pyi describes the compiled core as built: every name, every function's parameters and every
class's members (tools/lint.sh stubs regenerates it with pybind11-stubgen and compares it whole)."""

from __future__ import annotations

import ast
import re
from pathlib import Path

from pip_native import _core

STUB = Path(__file__).resolve().parents[1] / "pip_native" / "_core.pyi"


def _stub():
    tree = ast.parse(STUB.read_text())
    funcs, classes = {}, {}
    for node in tree.body:
        if isinstance(node, ast.FunctionDef):
            funcs.setdefault(node.name, []).append([a.arg for a in node.args.args + node.args.kwonlyargs])
        elif isinstance(node, ast.ClassDef):
            classes[node.name] = {n.name for n in node.body if isinstance(n, ast.FunctionDef)} | {
                n.target.id for n in node.body if isinstance(n, ast.AnnAssign)
            }
    return funcs, classes


def test_stub_names_match_the_core():
    funcs, classes = _stub()
    names = {n for n in dir(_core) if not n.startswith("__")}
    assert set(funcs) | set(classes) == names


def test_stub_signatures_match_the_core():
    funcs, _ = _stub()
    for name, overloads in funcs.items():
        doc = getattr(_core, name).__doc__
        sigs = re.findall(rf"^(?:\d+\. )?{name}\((.*)\) ->", doc, flags=re.M)
        built = [re.findall(r"(\w+)\s*:", s) for s in sigs]
        assert sorted(built) == sorted(overloads), name


def test_stub_class_members_match_the_core():
    _, classes = _stub()
    for name, members in classes.items():
        cls = getattr(_core, name)
        public = {m for m in vars(cls) if not m.startswith("_")} | {"__init__", "__repr__"} & set(vars(cls))
        assert public <= members | {"__init__", "__repr__"}, name
        assert {m for m in members if not m.startswith("_")} <= set(dir(cls)), name
