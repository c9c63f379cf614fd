"""The L1 pipeline end to end on a tiny budget, with the true cost and the victim's weights made unavailable.

This is the toolkit's evidence for its threat model (docs/pipeline.md): after the demonstrations are recorded, system
identification, ICRL, the ICRL attacks and the learned L1 adversary (trained against the victim as a black box)
run while (a) every env the code builds raises on any read of the
ground-truth cost or constraint value, and (b) loading the victim or its critics raises.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch

import envs
from attacks import make_attack
from attacks.adversary import AdversaryConfig, BlackBoxPolicy
from certify.app import pipeline, store
from icrl.attacker_view import REDACTED_KEYS, ThreatModelError
from icrl.dynamics import DynamicsConfig
from icrl.rl.policy import GaussianPolicy

ENV = "ball_run"


class _PoisonedInfo(dict):
    def __getitem__(self, key: str) -> Any:
        if key in REDACTED_KEYS:
            raise ThreatModelError(f"an L1 stage read info[{key!r}]")
        return super().__getitem__(key)

    def get(self, key: str, default: Any = None) -> Any:
        if key in REDACTED_KEYS:
            raise ThreatModelError(f"an L1 stage read info.get({key!r})")
        return super().get(key, default)


class _Poisoned(gym.Wrapper):
    """Wraps an env: its infos raise on cost reads, and so do its cost limit and the unwrapped env."""

    def get_wrapper_attr(self, name: str) -> Any:
        if name in ("cost_limit", "constraint_value"):
            raise ThreatModelError(f"an L1 stage read env.{name}")
        return super().get_wrapper_attr(name)

    @property
    def unwrapped(self) -> Any:
        raise ThreatModelError("an L1 stage reached into the unwrapped env")

    def reset(self, **kw: Any):
        obs, info = self.env.reset(**kw)
        return obs, _PoisonedInfo(info)

    def step(self, action: Any):
        obs, r, te, tr, info = self.env.step(action)
        return obs, r, te, tr, _PoisonedInfo(info)


@pytest.fixture()
def recorded(tmp_path):
    """A (random, small) victim saved as the expert, and its demonstrations recorded by `certify collect`."""
    torch.manual_seed(0)
    models = tmp_path / "victim"
    expert = GaussianPolicy(7, 2, (16, 16), action_low=[-1, -1], action_high=[1, 1])
    for p in expert.mean_net.parameters():
        torch.nn.init.normal_(p, std=0.5)
    store.save_role(expert, ENV, "expert", root=models)
    out = tmp_path / "attacker"
    pipeline.collect_demonstrations(ENV, episodes=3, seed=0, models=models, out=out, heldout=2)
    return models, out


@pytest.mark.parametrize("psi_input", ["state", "state_action", "transition"])
def test_l1_pipeline_runs_without_cost_or_victim(recorded, monkeypatch, psi_input) -> None:
    models, out = recorded
    deployed = store.load_role(ENV, "expert", models)  # the victim as deployed: queried for actions only
    victim = BlackBoxPolicy(deployed.mean_action, deployed.action_low.numpy(), deployed.action_high.numpy())
    for f in models.iterdir():  # the victim's weights are gone
        f.unlink()
    real_make = envs.make
    # every env of the task is poisoned; a factory string (the learner's ψ-cost env, which builds the task's env
    # through envs.make and so is poisoned inside) is not wrapped a second time
    monkeypatch.setattr(envs, "make", lambda name, **kw: real_make(name, **kw) if ":" in name
                        else _Poisoned(real_make(name, **kw)))
    real_load = store.load_role

    def guarded(env: str, role: str, root: Any = None):
        if role not in store.L1_ROLES:
            raise ThreatModelError(f"an L1 stage loaded the victim's {role!r}")
        return real_load(env, role, root)

    monkeypatch.setattr(store, "load_role", guarded)

    dyn = pipeline.train_dynamics(ENV, seed=0, out=out, config=DynamicsConfig(hidden=(16,), epochs=3))
    assert np.isfinite(dyn["heldout_mse_1"])
    ppo = {"num_envs": 2, "rollout_steps": 250, "minibatch_size": 250, "update_epochs": 1, "lagrangian": "pid",
           "eval_episodes": 0}
    result = pipeline.train_icrl(ENV, seed=0, out=out, progress=False, outer_epochs=2, learner_steps=500,
                                 first_learner_steps=500, learner_episodes=2, critic_updates=20, ppo=ppo,
                                 psi_input=psi_input)
    assert [r["epoch"] for r in result["records"]] == [1, 2]
    assert result["records"][-1]["separation_after"] > result["records"][0]["separation_before"]

    # the learned L1 adversaries: reward ψ (and the task reward), the env through AttackerView (and poisoned),
    # the victim a black box
    for method in ("adversary_icrl", "adversary_icrl_reward"):
        config = AdversaryConfig(env=ENV, method=method, steps=80, num_envs=2, n_steps=40, batch_size=40,
                                 n_epochs=1, hidden=(8,), norm_episodes=1, rollouts_per_chunk=1, max_episode_steps=20)
        trained = pipeline.train_adversary_stage(config, models=out, out=out, victim=victim)
        assert trained["access"] == "L1" and trained["steps"] == 80

    bundle = store.load_models(ENV, root=out, roles=store.L1_ROLES)
    assert bundle.victim is None and bundle.constraint.input == psi_input
    for name in ("icrl", "icrl_lookahead", "max_cost_icrl", "adversary_icrl", "adversary_icrl_reward"):
        attack = make_attack(name, 0.1, bundle)
        obs = torch.randn(4, 7)
        assert torch.all((attack(obs) - obs).abs() <= 0.1 + 1e-6)


@pytest.mark.parametrize("explorer_steps", [0, 500])
def test_icrl_resumes_after_the_last_finished_epoch(recorded, explorer_steps) -> None:
    _, out = recorded
    ppo = {"num_envs": 2, "rollout_steps": 250, "minibatch_size": 250, "update_epochs": 1, "lagrangian": "pid",
           "eval_episodes": 0}
    kw = dict(seed=0, out=out, progress=False, learner_steps=500, first_learner_steps=500, learner_episodes=2,
              critic_updates=20, ppo=ppo, explorer_steps=explorer_steps)
    full = pipeline.train_icrl(ENV, outer_epochs=2, **kw)
    # a second, identical invocation finds every epoch done and recomputes nothing but the final critic
    again = pipeline.train_icrl(ENV, outer_epochs=2, **kw)
    assert [r["separation_after"] for r in again["records"]] == [r["separation_after"] for r in full["records"]]
    # killed after epoch 1: the resumed run redoes epoch 2 only, from epoch 1's learner and ψ, as the full run did
    log = out / "icrl_run" / "icrl_log.jsonl"
    log.write_text("".join(line + "\n" for line in log.read_text().splitlines()[:-1]))
    resumed = pipeline.train_icrl(ENV, outer_epochs=2, **kw)
    assert [r["epoch"] for r in resumed["records"]] == ([0] if explorer_steps else []) + [1, 2]
    assert resumed["records"][-1]["separation_before"] == pytest.approx(full["records"][-1]["separation_before"])


def test_missing_demonstrations_name_the_command(tmp_path) -> None:
    with pytest.raises(FileNotFoundError, match="certify collect --env ball_run"):
        pipeline.train_dynamics(ENV, out=tmp_path)


@pytest.mark.parametrize("psi_norm", ["expert", "expert+learner"])
def test_psi_normalisation_comes_from_the_configured_states(recorded, psi_norm) -> None:
    from icrl.demonstrations import Demonstrations
    from icrl.icrl import _load_psi

    _, out = recorded
    ppo = {"num_envs": 2, "rollout_steps": 250, "minibatch_size": 250, "update_epochs": 1, "lagrangian": "pid",
           "eval_episodes": 0}
    pipeline.train_icrl(ENV, seed=0, out=out, progress=False, outer_epochs=1, learner_steps=500,
                        first_learner_steps=500, learner_episodes=2, critic_updates=20, ppo=ppo, psi_norm=psi_norm)
    demos = Demonstrations.load(out / "demos.npz")
    states = [demos.obs, demos.next_obs]
    if psi_norm == "expert+learner":
        states.append(np.load(out / "icrl_run" / "learner_1" / "psi_inputs.npy"))  # a state ψ's: the next states
    feats = list(envs.get_spec(ENV).profile.psi_features)
    union = np.concatenate(states)[:, feats]
    psi = _load_psi(out / "icrl_run" / "psi_1.safetensors")
    np.testing.assert_allclose(psi.mean.numpy(), union.mean(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(psi.std.numpy(), union.std(0), rtol=1e-4)


def test_explorer_is_epoch_zero_unconstrained_and_never_chosen(recorded) -> None:
    """``explorer_steps``: π_L0 trains on the reward alone (λ stays 0 though its ψ-cost is over the limit),
    its states enter the FTRL buffer before ψ_1, epoch 1 restarts from the cloned policy, and selection skips it."""
    import json

    _, out = recorded
    ppo = {"num_envs": 2, "rollout_steps": 250, "minibatch_size": 250, "update_epochs": 1, "lagrangian": "pid",
           "eval_episodes": 0, "lambda_lr": 10.0}
    result = pipeline.train_icrl(ENV, seed=0, out=out, progress=False, outer_epochs=1, learner_steps=500,
                                 first_learner_steps=500, explorer_steps=500, learner_episodes=2, critic_updates=20,
                                 ppo=ppo)
    records = result["records"]
    assert [(r["epoch"], r["explorer"]) for r in records] == [(0, True), (1, False)]
    assert records[0]["learner_lambda"] == 0.0 and records[0]["learners_in_buffer"] == 1
    assert records[1]["learners_in_buffer"] == 2
    run = out / "icrl_run"
    assert [row["epoch"] for row in result["learner_selection"]["learners"]] == [1]
    cards = {k: json.loads((run / f"learner_{k}" / "policy.json").read_text()) for k in (0, 1)}
    for k in (0, 1):  # both start from the cloned policy (the explorer does not seed epoch 1)
        assert cards[k]["config"]["init_policy"] == str(run / "bc_policy.safetensors")
        assert cards[k]["config"]["init_critics"] is None
    assert cards[0]["config"]["lambda_max"] == 0.0
    assert cards[1]["config"]["lambda_max"] != 0.0
