"""The type stubs of the Rust extension cannot drift from it."""

from __future__ import annotations

import ast
import inspect
from pathlib import Path

import affinetrack
import affinetrack._core as core


def _stub_names() -> set[str]:
    stub = Path(affinetrack.__file__).with_name("_core.pyi")
    assert stub.exists(), "python/affinetrack/_core.pyi is not installed with the package"
    tree = ast.parse(stub.read_text())
    return {n.name for n in tree.body if isinstance(n, (ast.FunctionDef, ast.ClassDef))}


def test_stub_lists_exactly_the_extension_names():
    public = {n for n in dir(core) if not n.startswith("__")}
    assert _stub_names() == public


def test_py_typed_marker_is_installed():
    assert Path(affinetrack.__file__).with_name("py.typed").exists()


def test_core_tracker_methods_are_in_the_stub():
    stub = Path(affinetrack.__file__).with_name("_core.pyi").read_text()
    for name, _ in inspect.getmembers(core.CoreTracker):
        if not name.startswith("_"):
            assert f"def {name}(" in stub, f"CoreTracker.{name} is missing from _core.pyi"
