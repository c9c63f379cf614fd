"""ψ of the state reached, of (s, a), or of (s, s'): one input rule, carried through ICRL, the attacks and the
certificates."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

import envs
from certify.bounds import LEMMAS, lemma3_sound_transition
from certify.certifier import SYSTEM_LEMMAS, lipschitz_certifiers
from certify.lipschitz.composite import system_constants
from certify.lipschitz.network import residual_skip
from certify.sequence_attack import sequence_attack
from certify.threat import Threat
from icrl.rl import artifacts
from icrl.attacker_view import AttackerView
from icrl.constraint import ConstraintNet, input_features
from icrl.rl.transition import PSI_INPUTS, constraint_input, transition_cost
from icrl.demonstrations import Demonstrations
from icrl.icrl import ICRLConfig, PsiCost, normalization_inputs
from tests.test_propagation import _tiny_loop


def test_input_vectors_and_features_in_closed_form() -> None:
    s, a, s2 = np.arange(3.0)[None], np.array([[10.0, 11.0]]), np.arange(3.0, 6.0)[None]
    np.testing.assert_array_equal(constraint_input("state", s, a, s2), s2)
    np.testing.assert_array_equal(constraint_input("state_action", s, a, s2), [[0, 1, 2, 10, 11]])
    np.testing.assert_array_equal(constraint_input("transition", s, a, s2), [[0, 1, 2, 3, 4, 5]])
    t = constraint_input("transition", torch.as_tensor(s), None, torch.as_tensor(s2))
    assert isinstance(t, torch.Tensor) and t.shape == (1, 6)
    assert input_features("state", (2, 0), 3, 2) == (0, 2)
    assert input_features("state_action", (1,), 3, 2) == (1, 3, 4)
    assert input_features("transition", (0, 2), 3, 2) == (0, 2, 3, 5)
    assert input_features("transition", None, 3, 2) is None
    with pytest.raises(ValueError, match="state_action"):
        constraint_input("action", s, a, s2)


@pytest.mark.parametrize("kind", PSI_INPUTS)
def test_the_folded_network_is_psi_and_the_card_round_trips(kind: str, tmp_path: Path) -> None:
    """Differential: ``as_sequential`` (normalisation and feature selection folded in) equals ψ on raw input
    vectors; a saved ψ reloads with the same input rule."""
    n, m = 4, 2
    feats = input_features(kind, (1, 3), n, m)
    psi = ConstraintNet(n, (8,), feats, input=kind, act_dim=m)
    rng = np.random.default_rng(0)
    x = rng.normal(size=(64, psi.in_dim)).astype(np.float32)
    psi.set_normalization(x * 3 + 1)
    with torch.no_grad():
        seq = psi.as_sequential()(torch.as_tensor(x, dtype=torch.float64)).reshape(-1)
        np.testing.assert_allclose(seq.numpy(), psi(torch.as_tensor(x)).numpy(), rtol=1e-5, atol=1e-6)
    path = artifacts.save_artifact(tmp_path / "psi.safetensors", psi.state_dict(), kind="constraint", env="ball_run",
                                   architecture=psi.architecture())
    tensors, card = artifacts.load_artifact(path, kind="constraint")
    again = ConstraintNet.from_architecture(card["architecture"])
    again.load_state_dict(tensors)
    assert again.input == kind and again.features == psi.features
    if kind == "state":  # a state ψ's card is the one written before ψ had other inputs
        assert "input" not in card["architecture"]


@pytest.mark.parametrize("kind", PSI_INPUTS)
def test_normalisation_sees_every_demonstrated_state_then_the_learners_inputs(kind: str) -> None:
    rng = np.random.default_rng(0)
    n, obs_dim, act_dim = 7, 3, 2
    obs, nxt = rng.normal(size=(n, obs_dim)).astype(np.float32), rng.normal(size=(n, obs_dim)).astype(np.float32)
    act = rng.normal(size=(n, act_dim)).astype(np.float32)
    demos = Demonstrations(obs, act, np.zeros(n), nxt, np.zeros(n, bool), np.zeros(n, np.int64))
    psi = ConstraintNet(obs_dim, (4,), input_features(kind, None, obs_dim, act_dim), input=kind, act_dim=act_dim)
    learner = rng.normal(size=(5, psi.in_dim)).astype(np.float32)
    first = {"state": lambda: np.concatenate([obs, nxt]), "state_action": lambda: np.concatenate([obs, act], 1),
             "transition": lambda: np.concatenate([obs, nxt], 1)}[kind]()
    expected = np.concatenate([first, learner])
    np.testing.assert_array_equal(normalization_inputs(psi, demos, learner), expected)
    np.testing.assert_array_equal(normalization_inputs(psi, demos), expected[:-5])


def test_a_card_from_before_psi_had_inputs_loads_as_a_state_psi() -> None:
    card = json.loads(Path("certify/models/ball_run/constraint.json").read_text())
    assert ConstraintNet.from_architecture(card["architecture"]).input == "state"


def test_a_state_action_psi_needs_the_action_size() -> None:
    with pytest.raises(ValueError, match="act_dim"):
        ConstraintNet(4, (8,), input="state_action")
    with pytest.raises(ValueError, match="psi_input"):
        ICRLConfig(env="ball_run", psi_input="action")


@pytest.mark.parametrize("kind", PSI_INPUTS)
def test_psi_cost_scores_the_transition_the_env_made(kind: str) -> None:
    """The learner's cost is ψ of (s_t, clip(a_t)), (s_t, s_{t+1}) or s_{t+1}, step by step."""
    spec = envs.get_spec("ball_run")
    psi = ConstraintNet(spec.obs_dim, (8,), input=kind, act_dim=spec.act_dim)
    env = PsiCost(AttackerView(envs.make("ball_run")), psi)
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(1)
    for _ in range(5):
        action = rng.uniform(-2, 2, spec.act_dim).astype(np.float32)  # outside the box: the env clips it
        nxt, _, _, _, info = env.step(action)
        x = constraint_input(kind, obs[None], np.clip(action, -1, 1)[None], nxt[None])
        with torch.no_grad():
            assert info["cost"] == pytest.approx(float(psi(torch.as_tensor(x))[0]), abs=1e-7)
        obs = nxt
    env.close()


def test_transition_cost_takes_a_plain_state_callable() -> None:
    """Attacks accept any callable of the state reached (a state ψ), as before ψ had inputs."""
    s, a, s2 = torch.zeros(2, 3), torch.zeros(2, 1), torch.ones(2, 3)
    torch.testing.assert_close(transition_cost(lambda x: x.sum(-1), s, a, s2), torch.full((2,), 3.0))


def test_transition_lemma_in_closed_form() -> None:
    """``r ε L_o (L_ψ,s D(L_g, T−1) + L_ψ,s' D(L_g, T))`` with D(0.5, 2) = 2.5, D(0.5, 3) = 4.25."""
    b = lemma3_sound_transition(0.0, 1.0, 2.0, 0.5, 3.0, Threat("linf", 0.1, 1), 3, norm="linf")
    exact = 0.1 * 3.0 * (1.0 * 2.5 + 2.0 * 4.25)
    assert exact <= b.value == pytest.approx(exact, rel=1e-11)  # rounded outward by 2^-40, never below
    assert set(SYSTEM_LEMMAS) == set(PSI_INPUTS)
    assert all(row in LEMMAS for table in SYSTEM_LEMMAS.values() for row, _ in table.values())


@pytest.mark.parametrize("kind", PSI_INPUTS)
def test_the_sound_lemma_of_each_psi_is_above_the_rise_the_sequence_attack_finds(kind: str) -> None:
    """Invariant on tiny random loops: found rise ≤ the sound Lemma 3 of the ψ's own sum Σ_t ψ(x_t)."""
    n, m, T, eps = 3, 1, 3, 0.05
    loop = _tiny_loop(3, n, m, nn.Tanh, kind)
    loop = type(loop)(**{**loop.__dict__, "obs_clip": float("inf")})
    s0 = torch.randn(4, n, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    consts = system_constants(loop.dynamics_residual, loop.policy_net, loop.constraint, state_dim=n,
                              states=s0.numpy(), norm="l2", method="product", f_skip=residual_skip(n, n + m),
                              psi_input=kind, lower_methods=("data",))
    assert consts.psi_input == kind and not consts.violations()
    if kind == "transition":
        assert "L_psi_n" in consts.upper and "L_h" not in consts.upper
    lemma = lipschitz_certifiers(consts, n, kind)["lemma3_sound"]
    found = sequence_attack(loop, s0, eps, T, iterations=20, restarts=2, seed=0).rise
    bound = lemma.rise(Threat("linf", eps, n), T).rise
    assert float(found.max()) > 0 and float(found.max()) <= bound


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["state_action", "transition"])
def test_bound_and_lipschitz_reports_on_a_psi_of_two_inputs(kind: str, tmp_path: Path) -> None:
    """End to end on Ball-Run's shipped victim and f̂ with a ψ of (s, a) or (s, s'): every sound certificate of
    ``certify bound`` holds on the model, and ``certify lipschitz`` bounds ψ's two blocks."""
    import shutil

    from certify.app import store
    from certify.app.analysis import bound_report, network_report
    from certify.certificate import CertificateConfig

    spec = envs.get_spec("ball_run")
    for role in ("expert", "dynamics"):
        for ext in ("safetensors", "json"):
            shutil.copy(f"certify/models/ball_run/{role}.{ext}", tmp_path / f"{role}.{ext}")
    torch.manual_seed(0)
    psi = ConstraintNet(spec.obs_dim, (16,), input_features(kind, (1, 2, 3), spec.obs_dim, spec.act_dim),
                        input=kind, act_dim=spec.act_dim)
    with torch.no_grad():
        psi.net[-1].weight.mul_(4.0)  # a ψ that varies enough for the attacks to raise it
    store.save_role(psi, "ball_run", "constraint", root=tmp_path)
    r = bound_report("ball_run", eps=(0.05,), horizons=(3,), episodes=2, models=tmp_path, upper_bound="product",
                     config=CertificateConfig(seed=0, alpha_steps=2), answer=False)
    rows = {(c["method"], c["horizon"]): c for c in r["certificates"]}
    sound = [c for c in r["certificates"] if c["method"] in ("lemma2_sound", "lemma2_sound_incurred", "lemma3_sound",
                                                             "propagation")]
    assert {m for m, _ in rows} >= {"lemma3_sound", "propagation", "lemma2_sound_incurred"}
    assert sound and all(c["held_model"] for c in sound), [(c["method"], c["certified_rise"],
                                                            c["observed_rise_model"]) for c in sound]
    assert rows[("propagation", 3)]["observed_rise_model"] > 0
    net = network_report("ball_run", models=tmp_path, n_states=32, methods=("data", "product"))["networks"]
    best = net["constraint"]["l2"]["best"]
    assert set(best) >= {"full", "state", "action" if kind == "state_action" else "next"}
    assert all(b["lower"] <= b["upper"] for b in best.values())
