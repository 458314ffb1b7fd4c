"""Runs the ```python blocks of docs/python.md, in order, in one namespace, in the current
directory: the walk-through must need nothing but the installed gyrocal (and NumPy).

    python -I tests/python/walkthrough.py docs/python.md

(-I keeps the repository off sys.path, so the installed package is the one imported.) Used by
tests/python/test_docs.py and, in a fresh virtual environment outside the repository, by
scripts/test.sh.
"""

import re
import sys
import time
from pathlib import Path

BLOCK = re.compile(r"^```python[ \t]*\n(.*?)^```[ \t]*$", re.DOTALL | re.MULTILINE)


def python_blocks(doc):
    return BLOCK.findall(Path(doc).read_text(encoding="utf-8"))


def run(doc, out=None):
    """Executes every block of `doc`; raises AssertionError naming the block that failed."""
    namespace = {"__name__": "python_md"}
    for i, code in enumerate(python_blocks(doc)):
        started = time.perf_counter()
        try:
            exec(compile(code, f"{doc}:block{i}", "exec"), namespace)
        except Exception as e:
            raise AssertionError(f"python block {i} of {doc} failed: {e!r}\n{code}") from e
        if out is not None:
            print(f"block {i}: {time.perf_counter() - started:.1f} s", file=out)
    return namespace


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: python -I walkthrough.py docs/python.md")
    import gyrocal

    print(f"running {sys.argv[1]} with gyrocal {gyrocal.__version__} from {gyrocal.__file__}")
    run(sys.argv[1], out=sys.stdout)
    print("walk-through ok")
