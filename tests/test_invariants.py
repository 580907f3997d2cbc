"""The invariant suite (spec/invariants.md): the oracle passes it, and each invariant catches a backend
that violates it (its mutant in deformer_ref.golden.mutants, or a small hand-made one)."""

import json
import pathlib
import re
import subprocess
import sys
import types

import numpy as np
import pytest

import deformer_ref
from deformer_ref import cli
from deformer_ref.golden import invariants
from deformer_ref.golden.mutants import catalogue as runner

ROOT = pathlib.Path(__file__).resolve().parents[1]

# each invariant -> a mutant of the catalogue that violates it (spec/invariants.md lists the same pairs)
CATCHES = {
    "INV-1": "nn_softmax_unshifted",
    "INV-2": "layer_norm_rms",
    "INV-3": "layer_norm_unbiased",
    "INV-4": "leaky_slope_02",
    "INV-5": "softmax_wrong_axis",
    "INV-6": "sdpa_causal_default",
    "INV-7": "mha_padding_mask_inverted",
    "INV-8": "mha_no_scale",
    "INV-9": "pos_added_to_values",
    "INV-10": "prenorm_instead_of_postnorm",
    "INV-11": "decoder_intermediate_unnormed",
    "INV-12": "encoder_mask_ignored",
    "INV-13": "sine_x_before_y",
    "INV-14": "sine_1d_not_interleaved",
    "INV-15": "heatmap_no_half_pixel",
    "INV-16": "heatmap_ignores_beta",
    "INV-17": "rodrigues_eps_float32",
    "INV-18": "aa_via_arccos",
    "INV-19": "rot6d_rows",
    "INV-20": "quaternion_xyzw",
    "INV-21": "mano_global_orient_transposed",
    "INV-22": "joints_from_posed_mesh",
    "INV-23": "mano_posedirs_without_identity",
    "INV-24": "left_fix_applied",
    "INV-25": "hands_mean_before_pca",
    "INV-26": "wrong_fingertips",
    "INV-27": "paper_eq2_backward",
    "INV-28": "softmax_no_max_subtraction",
    "INV-29": "fusion_mean_not_softmax",
    "INV-30": "maxmse_without_square",
    "INV-31": "maxmse_weights_by_max",
    "INV-32": "joint2d_mask_on_pred",
    "INV-33": "gru_time_reversed",
    "INV-34": "gru_bhn_outside",
    "INV-35": "attention_pool_uniform",
    "INV-36": "procrustes_forced_det",
    "INV-37": "mpjpe_rmse",
    "INV-38": "auc_strict",
    "INV-39": "fscore_non_strict",
    "INV-40": "accel_no_visibility",
    "INV-41": "model_side_from_first",
    "INV-42": "model_roots_after_coord_change",
    "INV-43": "mano_posedirs_column_major",
    "INV-44": "mano_centre_with_trans",
    "INV-45": "ffn_gelu",
    "INV-46": "roi_aligned_flipped",
    "INV-47": "roi_sampling_ratio_2",
    "INV-48": "resize_align_corners",
    "INV-49": "backbone_relu",
}
# more one-bug backends caught by the sub-checks added to an invariant
ALSO_CATCHES = {
    "INV-3": "layer_norm_eps_outside_sqrt",
    "INV-8": "mha_no_out_proj_bias",
    "INV-14": "sine_temperature_ignored",
    "INV-33": "gru_bidirectional_halves_swapped",
    "INV-38": "pck_pooled_keypoints",
    "INV-39": "fscore_precision_recall_swapped",
    "INV-40": "accel_squared_norm",
    "INV-47": "roi_aligned_flipped",
}


def _shown(text):  # hypothesis prints the shrunk example as "Falsifying example" (< 6.16x) or "Failing test case"
    return "Falsifying example" in text or "Failing test case" in text


MUTANTS = {name: be for name, be, _ in runner.load_mutants()}


def test_registry_size_ids_and_docs():
    invs = invariants.select()
    assert len(invs) >= 25
    assert [i.id for i in invs] == [f"INV-{k}" for k in range(1, len(invs) + 1)]
    for inv in invs:
        assert re.match(r"[A-Z]+-\d", inv.doc), f"{inv.id} docstring must start with its spec ID"
        assert inv.calls and all("." in c for c in inv.calls)
    assert set(CATCHES) == {i.id for i in invs}, "every invariant needs a mutant it catches"


def _cited(doc):
    """The spec IDs a docstring's lead cites: "MANO-5/7/8: ..." -> MANO-5, MANO-7, MANO-8; "HM-1..3" -> HM-1..HM-3."""
    lead = re.match(r"[A-Z]+-\d+(?:(?:/|\.\.)(?:[A-Z]+-)?\d+)*", doc).group(0)
    out, prefix, prev = set(), None, None
    for sep, pre, num in re.findall(r"(^|/|\.\.)([A-Z]+-)?(\d+)", lead):
        prefix, n = pre or prefix, int(num)
        out |= {f"{prefix}{k}" for k in (range(prev + 1, n + 1) if sep == ".." else [n])}
        prev = n
    return out


def test_each_invariant_lives_in_its_component_module_named_by_a_spec_id():
    comps = [c for c in deformer_ref.COMPONENTS if c != "params"]
    assert invariants.FILES == tuple(comps)
    for inv in invariants.select():
        assert inv.component in comps and inv.body.__module__ == f"deformer_ref.golden.invariants.{inv.component}"
        doc = "model" if inv.spec.startswith(("MODEL-", "PARAM-")) else inv.component
        assert f"**{inv.spec}**" in (ROOT / "spec" / f"{doc}.md").read_text() or re.search(
            rf"(^|\n)(\| {inv.spec} \||## {inv.spec} )", (ROOT / "spec" / f"{doc}.md").read_text()
        ), f"{inv.id}: {inv.spec} is not an ID of spec/{doc}.md"
        assert inv.spec in _cited(inv.doc), f"{inv.id} docstring must cite {inv.spec} first"
    assert {c for i in invariants.select() for c in [i.component]} == set(comps)


def test_spec_lists_every_invariant():
    text = (ROOT / "spec" / "invariants.md").read_text()
    for inv in invariants.select():
        assert re.search(rf"\*\*{inv.id}\*\* `{inv.name}` \({inv.spec}[;)]", text), (
            f"spec/invariants.md lacks {inv.id} {inv.name}"
        )
        assert f"`{CATCHES[inv.id]}`" in text


@pytest.mark.parametrize("backend", ["deformer_ref", "deformer_ref.golden.runner.float32_backend"])
def test_oracle_and_float32_oracle_pass_every_invariant(backend):
    rep = invariants.run(backend, profile="float32")
    assert rep.failed == [] and rep.skipped == [], rep.to_markdown()
    assert len(rep.passed) == len(invariants.INVARIANTS)


def test_oracle_passes_the_float64_profile_where_cheap():
    rep = invariants.run(deformer_ref, only="nn,rotation,fusion,losses,metrics", profile="float64")
    assert rep.passed and rep.failed == [], rep.to_markdown()


@pytest.mark.parametrize(
    "inv_id,mutant",
    sorted(list(CATCHES.items()) + list(ALSO_CATCHES.items()), key=lambda kv: (int(kv[0].split("-")[1]), kv[1])),
)
def test_each_invariant_catches_its_mutant(inv_id, mutant):
    rep = invariants.run(MUTANTS[mutant], only=inv_id, hypothesis_profile="fast")
    assert rep.failed == [inv_id], rep.to_markdown()


def test_failure_is_shrunk_and_reported():
    mean_loss = lambda p, t, reduction="mean": np.mean(np.sum((np.asarray(p) - t) ** 2, -1), -1)
    rep = invariants.run({"losses": {"max_mse": mean_loss}}, only="INV-30", hypothesis_profile="ci")
    assert rep.failed == ["INV-30"]
    r = rep.results[0]
    assert _shown(r.example) and "Draw" in r.example and "pred" in r.example
    md, js = rep.to_markdown(), json.loads(rep.to_json())
    assert "INV-30" in md and _shown(md) and "--only INV-30" in md
    assert js["failed"] == ["INV-30"] and js["summary"] == "0 passed, 1 failed, 0 skipped"


def test_missing_functions_and_not_implemented_skip_with_reason():
    def nope(*a, **k):
        raise NotImplementedError("not ported yet")

    be = types.SimpleNamespace(nn=types.SimpleNamespace(relu=deformer_ref.nn.relu, leaky_relu=nope))
    rep = invariants.run(be, only="nn")
    by = {r.id: r for r in rep.results}
    assert by["INV-4"].status == "skip" and "NotImplementedError: not ported yet" in by["INV-4"].message
    assert by["INV-1"].status == "skip" and "no nn.softmax" in by["INV-1"].message
    assert rep.passed == [] and not rep.ok


def test_timeout_abandons_a_hanging_invariant_and_goes_on(capsys):  # INV-R: --timeout
    import threading
    import time

    release = threading.Event()

    def hang(*a, **k):
        release.wait(60)  # a backend stuck in a call
        return deformer_ref.nn.softmax(*a, **k)

    be = {"nn": {"softmax": hang, "relu": deformer_ref.nn.relu, "leaky_relu": deformer_ref.nn.leaky_relu}}
    t = time.perf_counter()
    try:
        rep = invariants.run(be, only="INV-1,INV-4", timeout=1.0)
    finally:
        release.set()
    by = {r.id: r for r in rep.results}
    assert by["INV-1"].status == "error" and "did not finish within 1 s" in by["INV-1"].message
    assert by["INV-4"].status == "pass" and time.perf_counter() - t < 30
    with pytest.raises(ValueError, match="timeout"):
        invariants.run(be, only="INV-4", timeout=0)
    assert cli.main(["invariants", "deformer_ref", "--only", "INV-4", "--timeout", "-1"]) == 2
    assert "--timeout" in capsys.readouterr().err


def test_complex_outputs_fail_instead_of_losing_their_imaginary_part():  # INV-R2
    be = {"nn": {"relu": lambda x: deformer_ref.nn.relu(x) + 0j, "leaky_relu": deformer_ref.nn.leaky_relu}}
    rep = invariants.run(be, only="INV-4")
    assert rep.failed == ["INV-4"], rep.to_markdown()
    assert "complex128" in rep.results[0].message


def test_dict_and_attribute_layouts():
    rep = invariants.run({"nn": {"relu": deformer_ref.nn.relu, "leaky_relu": deformer_ref.nn.leaky_relu}}, only="INV-4")
    assert rep.passed == ["INV-4"]
    bad = {"nn": {"relu": deformer_ref.nn.relu, "leaky_relu": lambda x, s=0.01: np.where(x > 0, x, s * np.abs(x))}}
    assert invariants.run(bad, only="INV-4").failed == ["INV-4"]


def test_only_patterns():
    ids = lambda p: [i.id for i in invariants.select(p)]
    assert ids("INV-1") == ["INV-1"]
    assert ids("INV-1*") == ["INV-1"] + [f"INV-{k}" for k in range(10, 20)]
    assert set(ids("rotation")) == {"INV-17", "INV-18", "INV-19", "INV-20"}
    assert ids("fusion.fuse") == ["INV-27", "INV-29"]
    assert ids("softmax_distribution_shift,INV-2") == ["INV-1", "INV-2"]
    assert ids("ATTN-6") == ["INV-6"] and ids("NN-2") == ["INV-2", "INV-3"]  # by the spec ID they check
    assert ids("MET-*") == ["INV-36", "INV-37", "INV-38", "INV-39", "INV-40"] and ids("ROT-1") == ["INV-17"]


def test_cli(tmp_path, capsys):
    out = tmp_path / "r.json"
    assert cli.main(["invariants", "deformer_ref", "--only", "nn", "-q", "--report", str(out)]) == 0
    assert json.loads(out.read_text())["passed"] == ["INV-1", "INV-2", "INV-3", "INV-4"]
    assert "4 passed, 0 failed, 0 skipped" in capsys.readouterr().out
    spec = "deformer_ref.golden.mutants.nn:leaky_slope_02"
    assert cli.main(["invariants", spec, "--only", "INV-4", "-q", "--report", str(tmp_path / "r.md")]) == 1
    text = capsys.readouterr().out
    assert "FAIL INV-4" in text and _shown(text) and "0 passed, 1 failed, 0 skipped" in text
    assert "## INV-4" in (tmp_path / "r.md").read_text()
    assert cli.main(["invariants", "deformer_ref", "--only", "zzz_nothing", "-q"]) == 2
    assert cli.main(["invariants", "no_such_module_xyz"]) == 2


def _pytest(tmp_path, *args):
    (tmp_path / "test_empty.py").write_text("def test_nothing():\n    assert True\n")
    return subprocess.run(
        [
            sys.executable,
            "-m",
            "pytest",
            "-p",
            "no:cacheprovider",
            str(tmp_path / "test_empty.py"),
            "--rootdir",
            str(tmp_path),
            "-rs",
            *args,
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )


def test_plugin_items_selection_and_failures(tmp_path):
    run = _pytest(tmp_path, "--deformer-backend=deformer_ref", "--deformer-invariants", "-k", "heatmap or INV-4:", "-v")
    assert run.returncode == 0, run.stdout[-3000:]
    for name in (
        "invariant[INV-4:relu_leaky_relu_parts]",
        "invariant[INV-15:soft_argmax_one_hot_peak_and_roi]",
        "invariant[INV-16:soft_argmax_expectation_and_beta]",
    ):
        assert name in run.stdout
    assert "INV-1:" not in run.stdout and "golden[nn/relu]" not in run.stdout
    run = _pytest(
        tmp_path,
        "--deformer-backend=deformer_ref.golden.mutants.rotation:quaternion_xyzw",
        "--deformer-invariants",
        "--deformer-only-invariants",
        "INV-20,INV-4",
        "-k",
        "invariant",
    )
    assert run.returncode == 1, run.stdout[-3000:]
    assert "1 failed, 1 passed" in run.stdout and _shown(run.stdout)
    assert "deformer-ref invariants" in run.stdout and "--only INV-20" in run.stdout


def test_plugin_selects_invariants_by_spec_id(tmp_path):
    # -k matches an invariant item by the spec ID it checks (INV-R6) as well as by INV-n
    run = _pytest(
        tmp_path, "--deformer-backend=deformer_ref", "--deformer-invariants", "-k", "ATTN-6", "--collect-only", "-q"
    )
    assert run.returncode == 0, run.stdout[-3000:]
    items = [line for line in run.stdout.splitlines() if "invariant[" in line]
    assert items and all("INV-6:" in line for line in items), items
