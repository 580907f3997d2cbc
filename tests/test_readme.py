"""The README's examples run as written."""

import pathlib
import re

import pytest

README = pathlib.Path(__file__).resolve().parents[1] / "README.md"


def _blocks():
    return re.findall(r"```python\n(.*?)```", README.read_text(), re.S)


def test_numpy_example_runs():
    exec(compile(_blocks()[0], "README-example-1", "exec"), {})


def test_model_example_runs(capsys):
    exec(compile(_blocks()[1], "README-example-2", "exec"), {})
    assert "(2, 778, 3)" in capsys.readouterr().out


def test_torch_example_runs():
    pytest.importorskip("torch")
    exec(compile(_blocks()[2], "README-example-3", "exec"), {})
