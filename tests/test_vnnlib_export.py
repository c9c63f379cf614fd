"""`certify export-vnnlib`: the unrolled closed loop as ONNX + VNN-LIB, checked against the toolkit itself.

onnxruntime's forward pass of the exported network must equal :meth:`ClosedLoop.rollout` (float64 within 1e-9,
float32 within float32's rounding) on admissible perturbation sequences; the VNN-LIB file must parse with a
VNN-LIB parser package (``vnnlib``'s VNN-COMP reader, ``read_vnnlib_simple``) to exactly the threat's box and the
property's threshold; and the victim written beside it must re-import to the same actions, also when the victim
was itself imported from ONNX.  ``bench/vnnlib_export.py`` runs the 100-sequence check and times the export.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import shutil
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from click.testing import CliRunner
from torch import nn

from certify.app import vnnlib
from certify.bridge import initial_states
from certify.certificate import CertificateConfig, certify_loop
from certify.app.cli import cli
from certify.closed_loop import ClosedLoop
from certify.app.onnx_policy import torch_to_onnx
from certify.app.store import load_role, models_dir
from certify.app.vnnlib import UnrolledLoop, admissible_sequences, export_vnnlib, loop_to_onnx, onnx_gaps

onnx = pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")

ENV, EPS, T, STATE = "ant_velocity", 0.02, 20, 3


def read_vnnlib(path: Path, n_inputs: int) -> list[Any]:
    """VNN-COMP's reader of the ``vnnlib`` package: [(box, [(mat, rhs), …])], the spec meaning mat·y ≤ rhs."""
    compat = pytest.importorskip("vnnlib.compat")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "literal negation does not strictly follow SMT-LIB": VNN-COMP's -0.5
        return compat.read_vnnlib_simple(str(path), n_inputs, 1)


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """The Ant-Velocity problem of one initial state at T = 20 (float64), through the CLI."""
    out = tmp_path_factory.mktemp("vnnlib") / "ant"
    result = CliRunner().invoke(cli, ["export-vnnlib", "--env", ENV, "--eps", str(EPS), "--horizon", str(T),
                                      "--state", str(STATE), "--out", str(out), "--dtype", "float64", "--json"])
    assert result.exit_code == 0, (result.stderr, result.exception)
    loop = ClosedLoop.from_models(load_role(ENV, "expert"), load_role(ENV, "dynamics"), load_role(ENV, "constraint"))
    return {"out": out, "result": json.loads(result.stdout), "loop": loop, "s0": initial_states(ENV, [STATE]),
            "problem": json.loads((out / "problem.json").read_text())}


def test_exported_network_equals_the_rollout_in_float64(exported: dict[str, Any]) -> None:
    out, loop, s0 = exported["out"], exported["loop"], exported["s0"]
    n = loop.state_dim
    deltas = admissible_sequences(24, T, n, EPS, seed=11)  # not the sequences the command checked
    got, want = onnx_gaps((out / "loop.onnx").read_bytes(), loop, s0, deltas)
    assert np.abs(got - want).max() <= 1e-9
    assert np.ptp(want) > 1e-3  # the sequences move Σψ: the check compares functions, not one constant
    problem = exported["problem"]
    assert problem["s0"] == s0[0].tolist() and problem["state"] == STATE and problem["horizon"] == T
    assert abs(got[0] - problem["nominal"]) <= 1e-9  # δ = 0 is the nominal
    cert = certify_loop(loop, s0, EPS, T, CertificateConfig(threads=1), attack=False)
    assert problem["bound"] == float(cert.certified[0]) == problem["certificate"]["certified"]
    assert problem["threshold"] == problem["nominal"] + problem["bound"]
    assert problem["certificate"]["found"] <= problem["bound"] <= problem["certificate"]["trivial_cap"]
    assert problem["checks"]["max_abs_gap"] <= 1e-9 and problem["export_time_s"] <= 10.0
    assert sorted(p.name for p in out.iterdir()) == sorted(vnnlib.EXPORT_FILES)


def test_vnnlib_file_parses_to_the_threat_box_and_the_threshold(exported: dict[str, Any]) -> None:
    out, problem = exported["out"], exported["problem"]
    n_inputs = T * exported["loop"].state_dim
    cases = read_vnnlib(out / "property.vnnlib", n_inputs)
    assert len(cases) == 1
    box, specs = cases[0]
    assert np.array_equal(np.asarray(box, dtype=np.float64), np.tile([-EPS, EPS], (n_inputs, 1)))
    (mat, rhs), = specs  # one half-space: −Y_0 ≤ −threshold, i.e. the unsafe region Y_0 ≥ nominal + B
    assert np.array_equal(np.asarray(mat, dtype=np.float64), [[-1.0]])
    assert float(np.asarray(rhs).reshape(())) == -problem["threshold"]
    text = (out / "property.vnnlib").read_text()
    assert text.count("(declare-const X_") == n_inputs and text.count("(declare-const Y_0 Real)") == 1
    assert re.search(r"\d[eE][-+]?\d", text) is None  # plain decimals: SMT-LIB has no exponent notation


def test_written_policy_reimports_to_the_experts_actions(exported: dict[str, Any], tmp_path: Path) -> None:
    result = CliRunner().invoke(cli, ["import-policy", str(exported["out"] / "policy.onnx"), "--env", ENV,
                                      "--models", str(tmp_path / "m")])
    assert result.exit_code == 0, result.stderr
    again, expert = load_role(ENV, "expert", tmp_path / "m"), load_role(ENV, "expert")
    obs = expert.obs_norm.mean + 2 * expert.obs_norm.std * torch.randn(1000, expert.obs_dim,
                                                                         generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        assert float((again(obs) - expert(obs)).abs().max()) <= 1e-6


class AntActor(nn.Module):
    """The shipped Ant-Velocity victim as another trainer would export it: normalisation, clip, MLP, clamp."""

    def __init__(self) -> None:
        super().__init__()
        expert = load_role(ENV, "expert")
        self.net = nn.Sequential(*[type(m)() if not isinstance(m, nn.Linear) else m for m in expert.mean_net])
        self.register_buffer("mean", expert.obs_norm.mean.clone())
        self.register_buffer("std", expert.obs_norm.std.clone())
        self.register_buffer("low", expert.action_low.clone())
        self.register_buffer("high", expert.action_high.clone())
        self.clip = expert.obs_norm.clip

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.clamp(self.net(torch.clamp((obs - self.mean) / self.std, -self.clip, self.clip)), self.low,
                           self.high)


def test_a_policy_imported_from_onnx_exports_and_reimports_to_the_same_actions(tmp_path: Path) -> None:
    """ONNX policy → import-policy → export-vnnlib (its loop and its policy.onnx) → import-policy again."""
    actor = AntActor().eval()
    source = tmp_path / "actor.onnx"
    source.write_bytes(torch_to_onnx(actor, torch.zeros(1, 30), "observation", "actions"))
    models = tmp_path / "models"
    shutil.copytree(models_dir(ENV), models)
    run = CliRunner().invoke
    result = run(cli, ["import-policy", str(source), "--env", ENV, "--models", str(models), "--force"])
    assert result.exit_code == 0, result.stderr
    out = tmp_path / "problem"
    result = run(cli, ["export-vnnlib", "--env", ENV, "--eps", "0.05", "--horizon", "4", "--out", str(out),
                       "--models", str(models), "--dtype", "float64", "--clamp", "minmax"])
    assert result.exit_code == 0, result.stderr
    imported = load_role(ENV, "expert", models)
    loop = ClosedLoop.from_models(imported, load_role(ENV, "dynamics", models), load_role(ENV, "constraint", models))
    s0 = initial_states(ENV, [0])
    got, want = onnx_gaps((out / "loop.onnx").read_bytes(), loop, s0, admissible_sequences(8, 4, 30, 0.05, seed=5))
    assert np.abs(got - want).max() <= 1e-9
    result = run(cli, ["import-policy", str(out / "policy.onnx"), "--env", ENV, "--models", str(tmp_path / "again")])
    assert result.exit_code == 0, result.stderr
    again = load_role(ENV, "expert", tmp_path / "again")
    obs = actor.mean + 2 * actor.std * torch.randn(1000, 30, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        assert float((again(obs) - actor(obs)).abs().max()) <= 1e-6
        assert float((imported(obs) - actor(obs)).abs().max()) <= 1e-6


# -- the unrolled loop on small systems: every clamp, every ψ input, both dtypes ---------------------------------
def _small_loop(psi_input: str, seed: int = 0, clamped: bool = True) -> ClosedLoop:
    torch.manual_seed(seed)
    n, m = 3, 2
    psi_in = {"state": n, "state_action": n + m, "transition": 2 * n}[psi_input]
    policy = nn.Sequential(nn.Linear(n, 8), nn.Tanh(), nn.Linear(8, m))
    with torch.no_grad():
        policy[-1].weight.mul_(6.0 if clamped else 1.0)  # actions beyond the box, so the clamp acts
    dynamics = nn.Sequential(nn.Linear(n + m, 8), nn.Tanh(), nn.Linear(8, n))
    constraint = nn.Sequential(nn.Linear(psi_in, 8), nn.ReLU(), nn.Linear(8, 1), nn.Sigmoid())
    if not clamped:
        return ClosedLoop.from_networks(policy, dynamics, constraint, action_low=[-9.0, -9.0], action_high=[9.0, 9.0],
                                        constraint_input=psi_input)
    loop = ClosedLoop.from_networks(policy, dynamics, constraint, action_low=[-1.0, -1.0], action_high=[0.5, 2.0],
                                    obs_mean=[0.1, 0.0, -0.2], obs_std=[0.05, 0.3, 1.0], obs_clip=2.0,
                                    constraint_input=psi_input)
    # one side of the second action unbounded, as an imported policy's box may be (from_models accepts it)
    return dataclasses.replace(loop, action_low=torch.tensor([-1.0, -math.inf], dtype=torch.float64))


@pytest.mark.parametrize("psi_input", ["state", "state_action", "transition"])
@pytest.mark.parametrize("clamp", vnnlib.CLAMPS)
def test_unrolled_loop_equals_the_rollout_where_the_clamps_act(psi_input: str, clamp: str) -> None:
    loop = _small_loop(psi_input)
    s0 = torch.tensor([[0.3, -0.4, 0.8]], dtype=torch.float64)
    horizon, eps = 6, 0.3  # ε of several obs std: the observation clip and the action box are both active
    deltas = admissible_sequences(12, horizon, 3, eps, seed=2)
    with torch.no_grad():
        z = (s0 + deltas[:, 0] - loop.obs_mean) / loop.obs_std
        a = loop.mean_action(s0 + deltas[:, 0])
    assert bool((z.abs() > loop.obs_clip).any()) and bool(((a < loop.action_low) | (a > loop.action_high)).any())
    for dtype, tol in ((torch.float64, 1e-12), (torch.float32, 1e-4)):
        model = loop_to_onnx(UnrolledLoop(loop, s0, horizon, clamp=clamp, dtype=dtype))
        got, want = onnx_gaps(model, loop, s0, deltas)
        assert np.abs(got - want).max() <= tol, (dtype, np.abs(got - want).max())
    ops = {n.op_type for n in onnx.load_model_from_string(model).graph.node}
    assert ops.isdisjoint({"Max", "Min", "Clip"}) if clamp == "relu" else {"Max", "Min", "Clip"} <= ops


def test_the_exported_function_is_the_loop_of_that_state() -> None:
    """A negative control: another initial state, or a shifted perturbation layout, gives other outputs."""
    loop = _small_loop("state", clamped=False)
    s0, other = torch.tensor([[0.3, -0.4, 0.8]], dtype=torch.float64), torch.tensor([[0.0, 0.1, 0.2]],
                                                                                     dtype=torch.float64)
    deltas = admissible_sequences(6, 5, 3, 0.2, seed=3)
    got, _ = onnx_gaps(loop_to_onnx(UnrolledLoop(loop, s0, 5)), loop, s0, deltas)
    _, want_other = onnx_gaps(loop_to_onnx(UnrolledLoop(loop, other, 5)), loop, other, deltas)
    _, want_rolled = onnx_gaps(loop_to_onnx(UnrolledLoop(loop, s0, 5)), loop, s0, deltas.roll(1, dims=1))
    assert np.abs(got - want_other).min() > 1e-6 and np.abs(got[1:] - want_rolled[1:]).max() > 1e-6


# -- the command's refusals: exit 2, one line, nothing written ---------------------------------------------------
def _listing(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*"))


@pytest.mark.parametrize("args,needle", [
    (["--bound", "0"], "--bound"),
    (["--bound", "nan"], "--bound"),
    (["--horizon", "5000"], "horizon"),
    (["--eps", "-1"], "--eps"),
    (["--eps", "0"], "--eps must be > 0"),
    (["--state", "-2"], "--state"),
    (["--dtype", "float16"], "--dtype"),
    (["--models", "{root}/nowhere"], "does not exist"),
    (["--out", "{root}/a_file"], "is a file"),
])
def test_bad_options_exit_2_with_one_line(tmp_path: Path, args: list[str], needle: str) -> None:
    (tmp_path / "a_file").write_text("x")
    base = {"--env": ENV, "--eps": "0.01", "--out": str(tmp_path / "out")}
    for flag, value in zip(args[::2], args[1::2]):
        base[flag] = value.format(root=tmp_path)
    before = _listing(tmp_path)
    result = CliRunner().invoke(cli, ["export-vnnlib", *[x for kv in base.items() for x in kv]])
    assert result.exit_code == 2, (result.stderr, result.exception)
    lines = result.stderr.splitlines()
    assert result.stdout == "" and len(lines) == 1 and lines[0].startswith("certify: error: ")
    assert needle in lines[0], lines[0]
    assert _listing(tmp_path) == before


def test_existing_files_need_force_and_a_failed_check_leaves_nothing(tmp_path: Path,
                                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "property.vnnlib").write_text("mine\n")
    args = ["export-vnnlib", "--env", ENV, "--eps", "0.01", "--horizon", "2", "--out", str(out)]
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 2 and "pass --force" in result.stderr and len(result.stderr.splitlines()) == 1
    assert (out / "property.vnnlib").read_text() == "mine\n" and _listing(out) == ["property.vnnlib"]

    def wrong(model: bytes, loop: ClosedLoop, s0: torch.Tensor, deltas: torch.Tensor) -> tuple[Any, Any]:
        got, want = onnx_gaps(model, loop, s0, deltas)
        return got + 1e-3, want

    monkeypatch.setattr(vnnlib, "onnx_gaps", wrong)
    fresh = tmp_path / "fresh" / "problem"
    result = CliRunner().invoke(cli, [*args[:-1], str(fresh), "--force"])
    assert result.exit_code == 2 and "differs from ClosedLoop.rollout" in result.stderr
    assert _listing(tmp_path) == ["out", "out/property.vnnlib"]  # no folder, no temporary left behind
    monkeypatch.undo()
    result = CliRunner().invoke(cli, [*args, "--force", "--bound", "0.5"])
    assert result.exit_code == 0, result.stderr
    assert json.loads((out / "problem.json").read_text())["bound_source"] == "--bound"
    assert _listing(out) == sorted(vnnlib.EXPORT_FILES)


def test_export_vnnlib_api_matches_the_cli_defaults(tmp_path: Path) -> None:
    """float32 and relu clamps by default; the threshold is nominal + certificate."""
    r = export_vnnlib(ENV, 0.01, 3, 0, tmp_path / "p")
    assert r["dtype"] == "float32" and r["clamp"] == "relu" and r["bound_source"] == "certificate"
    assert r["threshold"] == r["nominal"] + r["certificate"]["certified"]
    assert r["checks"]["max_abs_gap"] <= vnnlib.TOLERANCE["float32"] * max(1.0, abs(r["nominal"]))
    graph = onnx.load_model_from_string((tmp_path / "p" / "loop.onnx").read_bytes()).graph
    assert [d.dim_value for d in graph.input[0].type.tensor_type.shape.dim] == [1, 3 * 30]
    assert graph.input[0].type.tensor_type.elem_type == 1  # FLOAT
