"""The type stubs shipped with gyrocal match the native module: same public names, and the
same docstrings (the stubs mirror the Rust doc comments of crates/gyrocal-py/src)."""

import ast
import inspect
from pathlib import Path

import gyrocal
from gyrocal import _gyrocal

PACKAGE = Path(gyrocal.__file__).parent


def parse(name):
    path = PACKAGE / name
    assert path.is_file(), f"{path} is not installed with the package"
    return ast.parse(path.read_text(encoding="utf-8"))


def public(names):
    return {n for n in names if not n.startswith("_") or n == "__version__"}


def test_marker_and_stubs_are_installed():
    assert (PACKAGE / "py.typed").is_file()
    parse("__init__.pyi")
    parse("_gyrocal.pyi")


def test_init_stub_re_exports_everything():
    tree = parse("__init__.pyi")
    exported = {
        alias.asname or alias.name
        for node in tree.body
        if isinstance(node, ast.ImportFrom)
        for alias in node.names
    }
    assert exported == set(gyrocal.__all__)
    assert set(gyrocal.__all__) == public(dir(_gyrocal))


def stub_docs(tree):
    """{dotted name: docstring} for every documented class, function and property."""
    docs = {}
    for node in tree.body:
        if isinstance(node, (ast.ClassDef, ast.FunctionDef)) and not node.name.startswith("_"):
            docs[node.name] = ast.get_docstring(node)
        if isinstance(node, ast.ClassDef):
            for member in node.body:
                if isinstance(member, ast.FunctionDef) and not member.name.startswith("_"):
                    docs[f"{node.name}.{member.name}"] = ast.get_docstring(member)
    return docs


def runtime_doc(dotted):
    obj = _gyrocal
    for part in dotted.split("."):
        obj = vars(obj)[part] if isinstance(obj, type) else getattr(obj, part)
    return inspect.cleandoc(obj.__doc__ or "")


def test_stub_docstrings_mirror_the_native_module():
    docs = stub_docs(parse("_gyrocal.pyi"))
    runtime_names = set()
    for name in public(dir(_gyrocal)):
        obj = getattr(_gyrocal, name)
        if isinstance(obj, type):
            runtime_names.add(name)
            runtime_names.update(f"{name}.{m}" for m in vars(obj) if not m.startswith("_"))
        elif callable(obj):
            runtime_names.add(name)
    assert set(docs) == runtime_names
    mismatched = [n for n, d in docs.items() if d != runtime_doc(n)]
    assert not mismatched, (
        "stub docstrings differ from the Rust doc comments for: " + ", ".join(sorted(mismatched))
    )
