"""End-to-end smoke runs of the model-reading commands on tiny models, and their bad-input errors."""

from __future__ import annotations

import json
import math

import pytest
import torch
from click.testing import CliRunner

from certify.app import pipeline, store
from certify.app.cli import cli
from icrl.constraint import ConstraintNet
from icrl.rl.critics import QCritic
from icrl.dynamics import DynamicsConfig
from icrl.rl.policy import GaussianPolicy

ENV = "ball_run"


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    """Tiny expert, learner, ψ, critics in one folder, with recorded demonstrations and a fitted f̂."""
    root = tmp_path_factory.mktemp("models")
    torch.manual_seed(0)
    for role in ("expert", "learner"):
        pol = GaussianPolicy(7, 2, (8, 8), action_low=[-1, -1], action_high=[1, 1])
        for p in pol.mean_net.parameters():
            torch.nn.init.normal_(p, std=0.5)
        store.save_role(pol, ENV, role, root=root)
    pipeline.collect_demonstrations(ENV, episodes=2, seed=0, models=root, out=root, heldout=1)
    pipeline.train_dynamics(ENV, out=root, config=DynamicsConfig(hidden=(8, 8), epochs=2))
    demos = pipeline.load_demonstrations(ENV, root)
    psi = ConstraintNet(7, (8, 8))
    psi.set_normalization(demos.obs)
    store.save_role(psi, ENV, "constraint", root=root)
    for role in ("victim_q_r", "victim_q_c", "learner_q_c_psi"):
        store.save_role(QCritic(7, 2, (8,)), ENV, role, root=root)
    return root


def _run(*args: str) -> tuple[int, str, str]:
    result = CliRunner().invoke(cli, list(args))
    return result.exit_code, result.stdout, result.stderr


def _json(*args: str) -> dict:
    code, out, err = _run(*args, "--json")
    assert code == 0, err or out
    return json.loads(out)


def test_bound_sound_forms_hold_on_the_model(models) -> None:
    r = _json("bound", "--env", ENV, "--models", str(models), "--eps", "0.05,0.2", "--horizon", "5", "--episodes", "3",
              "--no-answer")
    consts = r["constants"]["constants"]
    for name, c in consts.items():
        if c["lower"] is not None:
            assert c["lower"] <= c["upper"] * (1 + 1e-9), name
    sound = {"lemma2_sound", "lemma2_sound_incurred", "lemma3_sound", "propagation", "trivial"}
    for c in r["certificates"]:
        assert 0 <= c["eps"]
        if c["method"] in sound:
            assert c["held_model"], (c["eps"], c["horizon"], c["method"])  # theorems about f̂: must hold
        assert c["certified_rise"] is None or c["certified_rise"] >= 0
    by = {(c["method"], c["eps"], c["horizon"]): c["certified_rise"] for c in r["certificates"]}
    for e in (0.05, 0.2):  # the certificate is never above the cap
        assert by[("propagation", e, 5)] <= by[("trivial", e, 5)] + 1e-12


def test_budget_inverts_and_verifies(models) -> None:
    r = _json("budget", "--env", ENV, "--models", str(models), "--target-cost", "2", "--horizon", "5",
              "--verify", "--episodes", "2")
    for key, slope in r["slopes"].items():  # the Lipschitz forms invert in closed form: B(ε*) = B0 + C
        assert r["eps_star"][key] * slope == pytest.approx(2.0, rel=1e-9)
    star = r["eps_star"]["propagation"]
    assert star is None or star >= 0
    for key in ("lemma3_sound", "propagation"):
        if isinstance(r["verify"].get(key), list):
            # below a sound ε* the model's rise must stay under C (the certificates are theorems about f̂)
            assert all(v["under_target_model"] for v in r["verify"][key] if v["eps"] <= r["eps_star"][key])


def test_check_reports_every_condition(models) -> None:
    r = _json("check", "--env", ENV, "--models", str(models), "--eps", "0.1", "--horizon", "4", "--episodes", "2")
    assert set(r) >= {"theorem1", "lemma1", "lemmas23", "closed_loop", "vacuous_horizon"}
    l1 = r["lemma1"][0]
    assert l1["pgd"] >= l1["clean"] - 1e-9 and l1["sign_step"] >= l1["clean"] - 1e-6


def test_lipschitz_table_is_consistent(models) -> None:
    r = _json("lipschitz", "--env", ENV, "--models", str(models), "--states", "32")
    assert set(r["networks"]) == {"expert", "learner", "constraint", "dynamics"}
    for role, entry in r["networks"].items():
        for norm, rep in entry.items():
            assert rep["consistent"], (role, norm)


def test_attack_and_report_commands(models) -> None:
    r = _json("attack", "--env", ENV, "--models", str(models), "--method", "icrl", "--eps", "0.1", "--episodes", "2")
    assert r["attacked"]["max_perturbation"] <= 0.1 + 1e-6
    assert r["attack"]["access"] == "L1"
    rep = _json("icrl-report", "--env", ENV, "--models", str(models), "--episodes", "5")
    for key in ("auc", "auc_expert_learner"):
        assert 0 <= rep["psi"][key] <= 1 or math.isnan(rep["psi"][key])
    # Ball-Run's cost is a function of the state reached: the rule read off the observation ranks perfectly
    assert rep["psi"]["reference_auc"] > 0.999 or math.isnan(rep["psi"]["reference_auc"])
    plain = ("expert", "learner", "random")
    assert rep["psi"]["violating"] == sum(rep["psi"]["by_source"][k]["violating"] for k in plain)
    # the third set: the victim's states under Algorithm 1 and max-cost at the grid's middle ε
    assert rep["psi"]["attacked_sources"] == ["attacked_icrl", "attacked_max_cost"]
    assert rep["psi"]["attack_eps"] == 0.15
    a = rep["psi"]["auc_attacked"]
    assert a is None or math.isnan(a) or 0 <= a <= 1
    assert rep["dynamics"]["mse_10"] >= 0


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["bound", "--env", ENV, "--horizon", "0"], "must be an integer >= 1"),
        (["bound", "--env", ENV, "--eps", "nan"], "finite"),
        (["bound", "--env", ENV, "--eps", "-0.1"], "finite number from 0 to 1e+06"),
        (["budget", "--env", ENV, "--target-cost", "0"], "finite number > 0"),
        (["budget", "--env", ENV, "--target-cost", "-3"], "finite number > 0"),
        (["attack", "--env", ENV, "--method", "nope", "--eps", "0.1"], "'nope' is not one of"),
        (["attack", "--env", "ant", "--method", "icrl", "--eps", "0.1"], "unknown env"),
        (["attack", "--env", ENV, "--method", "icrl", "--eps", "inf"], "finite"),
        (["evaluate", "--env", ENV, "--models", "/nonexistent"], "does not exist"),
        (["train", "icrl", "--env", ENV, "--psi-features", "x,y"], "comma-separated indices"),
        (["attack", "--env", ENV, "--method", "icrl", "--eps", "0.1", "--lookahead", "0"], "must be an integer >= 1"),
        (["bound", "--env", ENV, "--upper-bound", "magic"], "'magic' is not one of"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(args: list[str], needle: str, tmp_path) -> None:
    before = sorted(p.name for p in tmp_path.iterdir())
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 2, result.output
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("certify: error:"), result.stderr
    assert needle in lines[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == before


def test_missing_artifact_is_a_user_error(tmp_path) -> None:
    result = CliRunner().invoke(cli, ["attack", "--env", ENV, "--models", str(tmp_path), "--method", "icrl", "--eps", "0.1"])
    assert result.exit_code == 2
    assert "certify train expert --env ball_run" in result.stderr


def test_pickle_checkpoint_is_refused_and_runs_nothing(tmp_path) -> None:
    import pickle

    marker = tmp_path / "pwned"

    class Payload:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    (tmp_path / "expert.safetensors").write_bytes(pickle.dumps(Payload()))
    (tmp_path / "expert.json").write_text("{}")
    result = CliRunner().invoke(cli, ["evaluate", "--env", ENV, "--models", str(tmp_path), "--episodes", "1"])
    assert result.exit_code == 2 and "pickle" in result.stderr
    assert not marker.exists()


def test_policy_of_the_wrong_size_is_refused(tmp_path) -> None:
    store.save_role(GaussianPolicy(30, 8, (8,), action_low=[-1] * 8, action_high=[1] * 8), "ant_velocity", "expert",
                    root=tmp_path)
    for suffix in (".safetensors", ".json"):
        (tmp_path / f"expert{suffix}").rename(tmp_path / f"x{suffix}")
    (tmp_path / "ball").mkdir()
    for suffix in (".safetensors", ".json"):
        (tmp_path / f"x{suffix}").rename(tmp_path / "ball" / f"expert{suffix}")
    result = CliRunner().invoke(cli, ["evaluate", "--env", ENV, "--models", str(tmp_path / "ball"), "--episodes", "1"])
    assert result.exit_code == 2
    assert "certify: error:" in result.stderr


def test_sdp_the_solver_fails_on(models, monkeypatch) -> None:
    import cvxpy as cp

    def failing_solve(self, *args, **kwargs):
        raise cp.error.SolverError("Solver 'CLARABEL' failed. Try another solver.")

    monkeypatch.setattr(cp.Problem, "solve", failing_solve)
    args = ["bound", "--env", ENV, "--models", str(models), "--eps", "0.05", "--horizon", "3", "--episodes", "1",
            "--upper-bound", "lipsdp-clarabel", "--no-answer"]
    code, out, err = _run(*args, "--strict-sdp")
    assert code == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and "SDP" in err and "--strict-sdp" in err, err
    # without --strict-sdp the failed certificate is dropped for the (sound) product bound, and reported so
    r = _json(*args)
    for name, c in r["constants"]["constants"].items():
        assert math.isfinite(c["upper"]), name


@pytest.mark.parametrize(("flags", "needle"), [(["--psi-features", "0,99"], "features must be distinct indices in [0, 7)"),
                                              (["--psi-grad-penalty", "-1"], "'--psi-grad-penalty': must be a finite number >= 0"),
                                              (["--psi-grad-penalty", "inf"], "'--psi-grad-penalty': must be a finite number >= 0"),
                                              (["--learner-ppo", '{"bogus": 1}'], "unknown config key(s) ['bogus']"),
                                              (["--learner-ppo", '{"seed": 1}'], "set by ICRL itself"),
                                              (["--learner-ppo", '{"init_log_std": "x"}'], "must be a number"),
                                              (["--learner-ppo", "[1]"], "must be a JSON object"),
                                              (["--explorer-steps", "-5"], "must be an integer >= 0")])
def test_bad_icrl_settings_are_refused_before_anything_is_written(models, tmp_path, flags, needle) -> None:
    import shutil

    for f in models.glob("demos*"):
        shutil.copy(f, tmp_path)
    before = sorted(p.name for p in tmp_path.iterdir())
    result = CliRunner().invoke(cli, ["train", "icrl", "--env", ENV, "--out", str(tmp_path), *flags])
    assert result.exit_code == 2 and needle in result.stderr, result.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == before
