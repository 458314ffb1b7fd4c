"""The type stubs shipped with gyrocal match the native module: same public names, and the
same docstrings (the stubs mirror the Rust doc comments of crates/gyrocal-py/src)."""

import ast
import inspect
from pathlib import Path

import pytest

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


def stub_signatures(tree):
    """{dotted name: [(parameter, keyword-only, default source or None)]} of the stubs'
    functions and methods (self and cls left out; properties and dunders other than __new__
    skipped)."""

    def params(fn):
        a = fn.args
        positional = a.posonlyargs + a.args
        defaults = [None] * (len(positional) - len(a.defaults)) + [ast.unparse(d) for d in a.defaults]
        out = [(p.arg, False, d) for p, d in zip(positional, defaults)]
        out += [
            (p.arg, True, None if d is None else ast.unparse(d))
            for p, d in zip(a.kwonlyargs, a.kw_defaults)
        ]
        return [p for p in out if p[0] not in ("self", "cls")]

    def wanted(fn):
        decorators = {ast.unparse(d) for d in fn.decorator_list}
        return "property" not in decorators and (not fn.name.startswith("_") or fn.name == "__new__")

    sigs = {}
    for node in tree.body:
        if isinstance(node, ast.FunctionDef) and wanted(node):
            sigs[node.name] = params(node)
        if isinstance(node, ast.ClassDef):
            for member in node.body:
                if isinstance(member, ast.FunctionDef) and wanted(member):
                    sigs[f"{node.name}.{member.name}"] = params(member)
    return sigs


def runtime_signature(dotted):
    obj = _gyrocal
    parts = dotted.split(".")
    for part in parts:
        obj = getattr(obj, part)
    if parts[-1] == "__new__":
        obj = getattr(_gyrocal, parts[0])  # the class's text signature is the constructor's
    sig = inspect.signature(obj)
    return [
        (
            p.name,
            p.kind is inspect.Parameter.KEYWORD_ONLY,
            None if p.default is inspect.Parameter.empty else repr(p.default),
        )
        for p in sig.parameters.values()
        if p.name not in ("self", "cls")
    ]


def test_stub_signatures_match_the_native_module():
    sigs = stub_signatures(parse("_gyrocal.pyi"))
    assert "calibrate_gyro" in sigs and "Camera.project" in sigs and "Attitude.__new__" in sigs
    mismatched = {
        name: (stub, runtime_signature(name))
        for name, stub in sigs.items()
        if stub != runtime_signature(name)
    }
    assert not mismatched, mismatched


def test_contract_signatures():
    """The signatures other issues rely on."""

    def shape(fn):
        return [(p.name, p.kind.name, p.default) for p in inspect.signature(fn).parameters.values()]

    empty = inspect.Parameter.empty
    assert shape(gyrocal.calibrate_gyro) == [
        ("t_att", "POSITIONAL_OR_KEYWORD", empty),
        ("euler", "POSITIONAL_OR_KEYWORD", empty),
        ("t_gyro", "POSITIONAL_OR_KEYWORD", empty),
        ("gyro", "POSITIONAL_OR_KEYWORD", empty),
        ("euler_cov", "KEYWORD_ONLY", None),
        ("gravity", "KEYWORD_ONLY", 9.80665),
        ("terms", "KEYWORD_ONLY", None),
        ("rate_noise_psd", "KEYWORD_ONLY", None),
        ("time_offset", "KEYWORD_ONLY", 0.0),
        ("max_time_offset", "KEYWORD_ONLY", None),
        ("progress", "KEYWORD_ONLY", None),
    ]
    assert shape(gyrocal.read_recording)[:5] == [
        ("path", "POSITIONAL_OR_KEYWORD", empty),
        ("rig", "POSITIONAL_OR_KEYWORD", None),
        ("topics", "POSITIONAL_OR_KEYWORD", None),
        ("start", "POSITIONAL_OR_KEYWORD", None),
        ("end", "POSITIONAL_OR_KEYWORD", None),
    ]
    assert all(kind == "KEYWORD_ONLY" for _, kind, _ in shape(gyrocal.read_recording)[5:])
    params = shape(gyrocal.simulate)
    assert params[0] == ("path", "POSITIONAL_OR_KEYWORD", empty)
    assert ("overwrite", "KEYWORD_ONLY", False) in params
    for name in ("K", "bias", "G", "time_offset", "std", "covariance", "residual_rms", "allan"):
        assert isinstance(vars(gyrocal.GyroCalibration)[name], type(vars(gyrocal.Camera)["f"])), name
    for cls in (gyrocal.Camera, gyrocal.GyroCalibration, gyrocal.Attitude, gyrocal.Sensor):
        assert callable(cls.to_dict) and callable(cls.from_dict), cls


def test_help_is_useful():
    import pydoc

    text = pydoc.render_doc(gyrocal, renderer=pydoc.plaintext)
    for name in gyrocal.__all__:
        assert name in text or name == "__version__", name  # pydoc shows it as VERSION
    assert f"VERSION\n    {gyrocal.__version__}" in text
    for phrase in ("millimetres", "read_recording", "simulate", "[x, y, z, w]"):
        assert phrase in gyrocal.__doc__, phrase


def test_mypy_stubtest_accepts_the_stubs(tmp_path):
    """mypy's stubtest compares every stub with the runtime object (names, signatures, kinds)."""
    import subprocess
    import sys

    pytest.importorskip("mypy.stubtest")
    result = subprocess.run(
        [sys.executable, "-m", "mypy.stubtest", "gyrocal"],
        cwd=tmp_path,  # its cache goes there
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stdout + result.stderr
