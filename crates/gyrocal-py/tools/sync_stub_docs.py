"""Rewrites the docstrings of python/gyrocal/_gyrocal.pyi from the installed native module.

The Rust doc comments in src/ are the source of the docstrings; the stubs mirror them (checked
by tests/python/test_stubs.py). After changing a doc comment, rebuild and install the wheel,
then run

    python crates/gyrocal-py/tools/sync_stub_docs.py

Only docstrings of classes, functions and methods that already exist in the stub are
replaced; signatures are edited by hand.
"""

import ast
import inspect
import sys
from pathlib import Path

from gyrocal import _gyrocal

STUB = Path(__file__).resolve().parents[1] / "python" / "gyrocal" / "_gyrocal.pyi"


def runtime_doc(dotted):
    obj = _gyrocal
    for part in dotted.split("."):
        obj = vars(obj)[part] if isinstance(obj, type) else getattr(obj, part)
    return inspect.cleandoc(obj.__doc__ or "")


def render(doc, indent):
    if '"""' in doc or "\\" in doc:
        raise SystemExit(f"docstring needs escaping, edit the stub by hand: {doc[:60]!r}")
    lines = doc.split("\n")
    if len(lines) == 1:
        return f'{indent}"""{doc}"""'
    body = "\n".join(indent + line if line.strip() else "" for line in lines)
    return f'{indent}"""{body[len(indent):]}\n{indent}"""'


def main():
    text = STUB.read_text(encoding="utf-8")
    lines = text.split("\n")
    edits = []  # (first line index, last line index, replacement)
    tree = ast.parse(text)

    def visit(node, dotted):
        body = node.body
        if (
            body
            and isinstance(body[0], ast.Expr)
            and isinstance(body[0].value, ast.Constant)
            and isinstance(body[0].value.value, str)
        ):
            first = body[0]
            indent = " " * first.col_offset
            edits.append((first.lineno - 1, first.end_lineno - 1, render(runtime_doc(dotted), indent)))

    for node in tree.body:
        if isinstance(node, (ast.ClassDef, ast.FunctionDef)):
            visit(node, node.name)
        if isinstance(node, ast.ClassDef):
            for member in node.body:
                if isinstance(member, ast.FunctionDef) and not member.name.startswith("_"):
                    visit(member, f"{node.name}.{member.name}")
    for first, last, new in sorted(edits, reverse=True):
        lines[first : last + 1] = new.split("\n")
    out = "\n".join(lines)
    if out != text:
        STUB.write_text(out, encoding="utf-8")
        print(f"updated {STUB}")
    else:
        print(f"{STUB} is up to date")
    return 0


if __name__ == "__main__":
    sys.exit(main())
