"""docs/python.md stays runnable: every ```python block runs, in order, in one namespace, with the
working directory at the repository root."""

import os
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "docs" / "python.md"
BLOCK = re.compile(r"^```python[ \t]*\n(.*?)^```[ \t]*$", re.DOTALL | re.MULTILINE)


def python_blocks():
    return BLOCK.findall(DOC.read_text(encoding="utf-8"))


def test_doc_has_python_blocks():
    assert len(python_blocks()) >= 5


def test_doc_python_blocks_run(monkeypatch):
    monkeypatch.chdir(ROOT)
    namespace = {"__name__": "python_md"}
    for i, code in enumerate(python_blocks()):
        try:
            exec(compile(code, f"{DOC}:block{i}", "exec"), namespace)
        except Exception as e:
            raise AssertionError(f"python block {i} of {DOC} failed: {e!r}\n{code}") from e
    assert os.getcwd() == str(ROOT)
