"""docs/python.md stays runnable: every ```python block runs, in order, in one namespace, in an
empty working directory (the walk-through needs no file of the repository)."""

import os
from pathlib import Path

import gyrocal
from walkthrough import python_blocks, run

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "docs" / "python.md"


def test_doc_has_python_blocks():
    assert len(python_blocks(DOC)) >= 10


def test_doc_python_blocks_run(monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)
    namespace = run(DOC)
    assert os.getcwd() == str(tmp_path)
    # The walk-through went from a recording to a gyro calibration.
    assert isinstance(namespace["cal"], gyrocal.GyroCalibration)
    assert namespace["rec"]["source"] == "recording"


def test_doc_mentions_every_public_name():
    text = DOC.read_text(encoding="utf-8")
    missing = [n for n in gyrocal.__all__ if n not in text and n not in ("__version__", "COVARIANCE_PARAMETERS")]
    assert not missing, missing
