"""check, invariants, the reports and the plugin never crash, hang, inject or destroy a file
(spec/golden-format.md GOLD-25..GOLD-34), and their messages point at the bug.

Each test is one reproducer: a hostile backend or path, run through the CLI (a subprocess where a
hang or a terminal is at stake) or the Python API.
"""

import json
import os
import pathlib
import subprocess
import sys
import types

import numpy as np
import pytest

import deformer_ref
from deformer_ref import cli, golden
from deformer_ref.golden.report import CaseResult, OutputResult, Report, compare, failure_message, html
from deformer_ref.golden.report.text import md_escape, printable
from deformer_ref.golden.runner import backends

ROOT = pathlib.Path(__file__).resolve().parents[1]

HOSTILE_BACKEND = """
import numpy as np

class Unprintable(AssertionError):
    def __str__(self):
        raise RuntimeError("no str for you")

class nn:
    @staticmethod
    def relu(x):
        raise Unprintable()

    @staticmethod
    def leaky_relu(x, negative_slope=0.01):
        raise AssertionError("\\x1b]0;pwned\\x07\\r0 failed\\n```\\n<img src=x onerror=alert(1)> | cell")
"""


def _cli(*args, cwd=ROOT, timeout=120):
    return subprocess.run(
        [sys.executable, "-m", "deformer_ref", *args], capture_output=True, text=True, cwd=cwd, timeout=timeout
    )


def _pytest(tmp_path, *args):
    (tmp_path / "test_empty.py").write_text("def test_nothing():\n    assert True\n")
    return subprocess.run(
        [sys.executable, "-m", "pytest", "-p", "no:cacheprovider", str(tmp_path / "test_empty.py")]
        + ["--rootdir", str(tmp_path), "-q", *args],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=300,
    )


@pytest.fixture
def hostile(tmp_path):
    (tmp_path / "hostile_be.py").write_text(HOSTILE_BACKEND)
    return tmp_path


def _ns(**comps):
    return types.SimpleNamespace(**{k: types.SimpleNamespace(**v) for k, v in comps.items()})


# ---------------------------------------------------------------------------- text helpers (GOLD-25)
def test_printable_escapes_every_control_and_bidi_character():
    s = "a\x1b[31m\r\n\t\x00\x7f\x9b\u202e\u2066\u2028\ud800\U000e0001 b"
    out = printable(s)
    assert out.isprintable() and out.startswith("a\\x1b[31m\\r\\n\\t\\x00\\x7f\\x9b\\u202e\\u2066\\u2028\\ud800")
    assert out.endswith("\\U000e0001 b") and printable("plain ünïcode C:\\x") == "plain ünïcode C:\\x"
    md = md_escape("```x``` | <b>&amp;</b>\n# h")
    assert "<" not in md and "\n" not in md and "&amp;amp;" in md and "\\`\\`\\`" in md and "\\|" in md


# ------------------------------------------------------------------- markdown / terminal (GOLD-26)
def test_check_markdown_escapes_fences_pipes_and_html():
    def evil(x):
        raise ValueError("```\n<img src=x onerror=alert(1)> | x \x1b]0;t\x07")

    rep = golden.check(_ns(nn={"relu": evil}), profile="float32", only="nn/relu", name="be`<i>|")
    md = rep.to_markdown()
    assert "<img" not in md and "<i>" not in md and "```" not in md and "\x1b" not in md
    row = next(ln for ln in md.splitlines() if ln.startswith("| nn/relu"))
    assert row.replace("\\|", "").count("|") == 8  # 7 cells: the message's pipe is escaped


def test_invariants_cli_survives_an_unprintable_assertion_and_escapes_the_terminal(hostile):
    out = _cli("invariants", "hostile_be", "--only", "INV-4", "-q", "--report", "r.md", cwd=hostile)
    assert out.returncode == 1, out.stderr[-2000:]
    assert "Traceback" not in out.stderr and "(unprintable" in out.stdout
    assert "\x1b" not in out.stdout + out.stderr and "\x07" not in out.stdout and "\r" not in out.stdout
    md = (hostile / "r.md").read_text()
    assert "(unprintable" in md and "<img" not in md and "\x1b" not in md


def test_invariants_markdown_block_cannot_be_closed_by_the_message():
    from deformer_ref.golden.invariants import InvariantReport, InvariantResult

    msg, example = "AssertionError: ```\n# pwned <b>x</b>\n```", "x = 1\n````\n# pwned too\n```"
    rep = InvariantReport("be", "float32", "ci", [InvariantResult("INV-4", "x", "nn", "fail", msg, example)])
    lines = rep.to_markdown().splitlines()
    fences = [i for i, ln in enumerate(lines) if ln == "`````"]  # longer than any backtick run inside
    assert len(fences) == 2 and not any(ln.startswith("```") for ln in lines[: fences[0]] + lines[fences[1] + 1 :])
    assert lines[fences[0] + 1 : fences[1]] == ["x = 1", "````", "# pwned too", "```"]
    outside = lines[: fences[0]] + lines[fences[1] + 1 :]
    assert not any(ln.startswith("#") and "pwned" in ln for ln in outside) and "<b>" not in "".join(outside)


def test_plugin_reports_an_unprintable_assertion_without_internalerror(hostile):
    run = _pytest(hostile, "--deformer-backend=hostile_be", "--deformer-invariants", "-k", "INV-4:")
    assert run.returncode == 1, run.stdout[-3000:]
    assert "INTERNALERROR" not in run.stdout + run.stderr and "(unprintable" in run.stdout


# ------------------------------------------------------------------------------ plugin (GOLD-31)
def test_plugin_backend_that_fails_to_load_is_a_usage_error(tmp_path):
    run = _pytest(tmp_path, "--deformer-backend=no_such_module_xyz")
    assert run.returncode == 4, run.stdout[-2000:] + run.stderr[-2000:]
    assert "INTERNALERROR" not in run.stdout + run.stderr and "cannot load backend" in run.stderr


def test_plugin_stops_the_session_on_keyboard_interrupt(tmp_path):
    (tmp_path / "ki_be.py").write_text(
        "class nn:\n    @staticmethod\n    def relu(x):\n        raise KeyboardInterrupt\n"
        "    @staticmethod\n    def leaky_relu(x, negative_slope=0.01):\n        raise KeyboardInterrupt\n"
    )
    run = _pytest(tmp_path, "--deformer-backend=ki_be", "-k", "golden and (nn/relu or nn/leaky)")
    assert run.returncode == 2, run.stdout[-3000:]
    assert "KeyboardInterrupt" in run.stdout + run.stderr and "failed" not in run.stdout.splitlines()[-1]


# ---------------------------------------------------------------------------- errstate (GOLD-30)
@pytest.mark.parametrize("mode", [{"under": "raise"}, {"all": "raise"}])
def test_a_backend_raising_numpy_errors_does_not_fail_a_correct_result(mode):
    def softmax(*a, **k):  # correct, but leaves numpy raising on underflow (the expected holds 2.6e-313)
        out = deformer_ref.nn.softmax(*a, **k)
        np.seterr(**mode)
        return out

    old = np.geterr()
    try:
        rep = golden.check(_ns(nn={"softmax": softmax}), profile="float64", only="nn/softmax_large_logits")
    finally:
        np.seterr(**old)
    assert rep.passed == ["nn/softmax_large_logits"], rep.results[0].message


# ------------------------------------------------------------------------------ HTML (GOLD-29)
def _html_report(headroom, **case):
    out = {"name": "out.intermediates.spatial_pos", "passed": False, "headroom": headroom, "max_abs": headroom}
    c = {"id": "model/x", "function": "model.forward", "status": "fail", "outputs": [out, dict(out, name="out")]}
    c.update(case)
    return {"backend": "be", "profile": "float32", "results": [c]}


@pytest.mark.parametrize("h", [1e308, 1.7976931348623157e308, float("inf"), float("nan"), 5e-324, 10**400, -1.0])
def test_html_accepts_any_float(h):
    page = html.render(_html_report(h))
    assert page.startswith("<!DOCTYPE html>") and "spatial_pos" in page


@pytest.mark.parametrize(
    "rep, err, named",
    [
        ([], TypeError, "report"),
        ({"results": 5}, TypeError, "results"),
        ({"results": [5]}, TypeError, "report['results'][0]"),
        ({"results": [{"outputs": [{"headroom": [1]}]}]}, TypeError, "headroom"),
        ({"results": [{"outputs": [{"headroom": "lots"}]}]}, ValueError, "headroom"),
        ({"results": [{"status": "weird"}]}, ValueError, "status"),
        ({"results": [{"id": 3}]}, TypeError, "id"),
        ({"results": [{"outputs": [{"worst_index": "ab"}]}]}, TypeError, "worst_index"),
        ({"results": [{"not_provided": [None]}]}, TypeError, "not_provided"),
        ({"backend": {"x": 1}}, TypeError, "backend"),
    ],
)
def test_html_render_validates_its_input_with_named_errors(rep, err, named):
    with pytest.raises(err) as info:
        html.render(rep)
    assert named in str(info.value), str(info.value)


def test_html_erratum_text_only_for_known_results_and_once():
    line = "known difference E-11"
    fail = html.render(_html_report(5.0, erratum="E-11", message="out: max abs 1"))
    assert line not in fail  # a real float32 failure of a tagged case is not the erratum
    msg = f"{line}: the official sine embeddings ... -- out: max abs 1"
    known = html.render(_html_report(5.0, erratum="E-11", status="known", message=msg))
    assert known.count(line) == 1
    known = html.render(_html_report(5.0, erratum="E-11", status="known", message="out: max abs 1"))
    assert known.count(line) == 1


# ------------------------------------------------------------------- messages that point (GOLD-33)
def test_compare_prints_got_and_expected_with_enough_digits_to_differ():
    g, e = 0.1 + 1e-12, 0.1
    o = compare("out", np.array([g]), np.array([e]), 1e-15, 0.0)
    got = o.message.split("got ", 1)[1].split(",", 1)[0]
    exp = o.message.split("expected ", 1)[1].rstrip(")")
    assert got != exp and abs(float(got) - g) < 1e-13 and float(exp) == e, o.message
    third = np.array([1 / 3])
    ulp = compare("out", np.nextafter(third, 1), third, 0.0, 0.0)  # one ulp apart: 16 digits needed
    assert "got 0.3333333333333334, expected 0.3333333333333333" in ulp.message, ulp.message
    assert "0.10000000000" in Report("be", "float32", [CaseResult("a/b", "f", "fail", outputs=[o])]).to_markdown()


def test_the_message_names_the_worst_output_nan_first():
    outs = [
        OutputResult("out.joints2d", False, headroom=3.6, message="joints2d: 3.6"),
        OutputResult("out.intermediates.temporal_pos", False, headroom=4780.0, message="temporal_pos: 4780"),
        OutputResult("out.ok", True, headroom=0.5),
    ]
    assert failure_message(outs) == "temporal_pos: 4780"
    outs.append(OutputResult("out.nan", False, headroom=float("nan"), message="nan one"))
    assert failure_message(outs) == "nan one" and failure_message(outs[2:3]) == ""


def test_check_names_the_worst_output():
    def mha(*a, **k):
        out, w = deformer_ref.attention.multi_head_attention(*a, **k)
        return out + 1e-3, w + 1.0  # the weights are far worse than the output

    rep = golden.check(_ns(attention={"multi_head_attention": mha}), profile="float32", only="attention/mha_self")
    assert rep.results[0].message.startswith("out.1:"), rep.results[0].message


def test_a_backend_exception_carries_the_backend_frame(tmp_path, monkeypatch):
    (tmp_path / "frame_be.py").write_text(
        "import numpy as np\n\n\ndef _inner(x):\n    return np.linalg.inv(np.zeros((2, 2)))\n\n\n"
        "class nn:\n    @staticmethod\n    def relu(x):\n        return _inner(x)\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    rep = golden.check(backends.load_backend("frame_be"), profile="float32", only="nn/relu")
    msg = rep.results[0].message
    assert "LinAlgError" in msg and "frame_be.py:5" in msg and "_inner" in msg, msg


def test_check_traceback_prints_the_whole_traceback_of_the_first_error(tmp_path):
    (tmp_path / "tb_be.py").write_text(
        "def _deep(x):\n    raise ValueError('deep down')\n\n\n"
        "class nn:\n    @staticmethod\n    def relu(x):\n        return _deep(x)\n"
    )
    out = _cli("check", "tb_be", "--only", "nn/relu", "--traceback", "-q", cwd=tmp_path)
    assert out.returncode == 1, out.stderr
    text = out.stdout + out.stderr
    assert "Traceback (most recent call last)" in text and "in relu" in text and "in _deep" in text
    assert "ValueError: deep down" in text


# ---------------------------------------------------------------------- report files (GOLD-32)
@pytest.fixture
def marker_backend(tmp_path):
    """A backend that records it was imported: a refused --report must refuse before the run."""
    (tmp_path / "marker_be.py").write_text(
        "import pathlib\npathlib.Path('imported').write_text('x')\nfrom deformer_ref import *  # noqa\n"
    )
    return tmp_path


@pytest.mark.parametrize("cmd", ["check", "invariants"])
@pytest.mark.parametrize("kind", ["dir", "fifo", "missing_parent", "symlink", "dangling_symlink"])
def test_a_bad_report_path_is_refused_before_the_run(marker_backend, cmd, kind):
    d = marker_backend
    target = d / "precious.txt"
    target.write_text("keep me")
    path = {"dir": "out.md", "fifo": "out.md", "missing_parent": "nope/out.md"}.get(kind, "out.md")
    if kind == "dir":
        (d / path).mkdir()
    elif kind == "fifo":
        os.mkfifo(d / path)
    elif kind == "symlink":
        (d / path).symlink_to(target)
    elif kind == "dangling_symlink":
        (d / path).symlink_to(d / "elsewhere.md")
    out = _cli(cmd, "marker_be", "--only", "nn/relu" if cmd == "check" else "INV-4", "-q", "--report", path, cwd=d)
    assert out.returncode == 2, out.stdout + out.stderr
    assert path in out.stderr and "Traceback" not in out.stderr
    assert not (d / "imported").exists() and target.read_text() == "keep me"
    assert not (d / "elsewhere.md").exists()


@pytest.mark.parametrize("spec", [b"no_such_module_xyz", b"deformer_ref:\xff", b"deformer_ref\xff"])
def test_a_failed_run_never_destroys_an_earlier_report(tmp_path, spec):
    rep = tmp_path / "r.md"
    rep.write_text("earlier report")
    args = [sys.executable.encode(), b"-m", b"deformer_ref", b"check", spec, b"--only", b"nn/relu", b"--report"]
    out = subprocess.run(args + [bytes(rep)], capture_output=True, cwd=tmp_path, timeout=120)
    assert out.returncode == 2 and rep.read_text() == "earlier report", out.stderr
    assert [p.name for p in tmp_path.iterdir()] == ["r.md"]  # no temporary file left


def test_report_is_replaced_atomically_with_the_new_content(tmp_path):
    rep = tmp_path / "r.json"
    rep.write_text("old")
    assert cli.main(["check", "deformer_ref", "--only", "nn/relu", "-q", "--report", str(rep)]) == 0
    assert json.loads(rep.read_text())["passed"] == ["nn/relu"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.json"]


@pytest.mark.parametrize("ext", [".md", ".json", ".html"])
def test_a_backend_name_that_is_not_utf8_still_gives_a_whole_report(tmp_path, ext):
    (tmp_path / os.fsdecode(b"be\xff.py")).write_text("from deformer_ref import *  # noqa\n")
    rep = tmp_path / f"r{ext}"
    rep.write_text("earlier report")
    args = [sys.executable.encode(), b"-m", b"deformer_ref", b"check", b"be\xff", b"--only", b"nn/relu", b"-q"]
    out = subprocess.run(args + [b"--report", bytes(rep)], capture_output=True, cwd=tmp_path, timeout=120)
    assert out.returncode == 0, out.stderr
    text = rep.read_bytes().decode("utf-8")  # whole, valid UTF-8: the name is escaped, not written raw
    assert "1 passed" in text and "\\udcff" in text.replace("\\\\", "\\")


def test_asking_for_a_paper_scale_case_that_was_never_generated_says_how_to_make_it(tmp_path, capsys):
    import shutil

    from deformer_ref.golden import store
    from deformer_ref.golden.cases import registry

    large = next(c.id for c in registry.CASES if c.large)
    d = tmp_path / "store"
    shutil.copytree(store.default_dir(), d, ignore=shutil.ignore_patterns("large"))
    assert cli.main(["check", "deformer_ref", "--only", large, "-q", "--golden-dir", str(d)]) != 0
    said = "".join(capsys.readouterr())
    assert "no case matches" not in said and f"regenerate --include-large --only {large}" in said


def test_an_unprintable_not_implemented_error_is_a_skip_with_a_reason():
    from deformer_ref.golden import invariants

    class Nope(NotImplementedError):
        def __str__(self):
            raise RuntimeError("no")

    def relu(x):
        raise Nope()

    rep = invariants.run(_ns(nn={"relu": relu, "leaky_relu": relu}), only="INV-4")
    assert rep.skipped == ["INV-4"] and "(unprintable)" in rep.results[0].message
