"""Tests of the victim trainer (PPO-Lagrangian), its policy, multipliers, GAE and the artifact format."""

from __future__ import annotations

import dataclasses
import json
import os
import pickle
import platform
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from certify.app.store import models_dir
from icrl.rl.artifacts import ArtifactError, load_critics, load_policy, save_critics, save_policy
from icrl.rl.evaluate import evaluate
from icrl.rl.lagrange import Lagrange, PIDLagrange
from icrl.rl.policy import GaussianPolicy, ValueNet
from icrl.rl.ppo_lagrangian import PPOLagConfig, config_to_command, gae, next_values, train

TOY = "icrl.toy_env:PointGoalEnv"


# ----------------------------------------------------------------------------------------------------------------
# Lagrange multipliers
# ----------------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "controller",
    [Lagrange(cost_limit=20.0, lr=0.05), PIDLagrange(cost_limit=20.0, kp=0.05, ki=0.02, kd=0.01)],
    ids=["lagrange", "pid"],
)
def test_multiplier_rises_above_limit_and_falls_to_zero_below(controller: Lagrange | PIDLagrange) -> None:
    assert controller.value == 0.0
    rising = [controller.update(60.0) for _ in range(20)]
    assert rising[0] > 0.0
    assert all(b >= a for a, b in zip(rising, rising[1:])), "lambda must not fall while the cost exceeds the limit"
    assert rising[-1] > rising[0]
    falling = [controller.update(0.0) for _ in range(200)]
    assert all(b <= a + 1e-12 for a, b in zip(falling, falling[1:])), "lambda must not rise below the limit"
    assert falling[-1] == 0.0
    assert min(falling) >= 0.0


def test_pid_anti_windup_responds_at_once_after_a_long_safe_period() -> None:
    pid = PIDLagrange(cost_limit=10.0, kp=0.0, ki=0.1, kd=0.0)
    for _ in range(1000):
        pid.update(0.0)  # far below the limit: without anti-windup the integral would reach -1000
    assert pid.value == 0.0
    assert pid.update(20.0) == pytest.approx(1.0)  # one step above the limit: λ = K_I·Δ immediately


def test_pid_with_only_integral_gain_is_gradient_ascent() -> None:
    costs = np.random.default_rng(0).uniform(0, 40, size=50)
    a, b = Lagrange(15.0, lr=0.03), PIDLagrange(15.0, kp=0.0, ki=0.03, kd=0.0)
    for c in costs:
        assert a.update(c) == pytest.approx(b.update(c))


@pytest.mark.parametrize("cls", [Lagrange, PIDLagrange])
def test_multiplier_state_roundtrip(cls: type) -> None:
    x, y = cls(5.0), cls(5.0)
    for c in (10.0, 2.0, 30.0):
        x.update(c)
    y.load_state_dict(json.loads(json.dumps(x.state_dict())))
    assert [x.update(c) for c in (7.0, 1.0)] == [y.update(c) for c in (7.0, 1.0)]


def test_multiplier_rejects_bad_arguments() -> None:
    with pytest.raises(ValueError, match="lr"):
        Lagrange(10.0, lr=-1.0)
    with pytest.raises(ValueError, match="d_delay"):
        PIDLagrange(10.0, d_delay=0)
    with pytest.raises(ValueError, match="episode cost"):
        Lagrange(10.0).update(float("nan"))


# ----------------------------------------------------------------------------------------------------------------
# GAE
# ----------------------------------------------------------------------------------------------------------------
def gae_reference(rewards, values, last_values, final_values, terminated, truncated, gamma, lam):
    """Plain-loop GAE straight from the definition A_t = Σ_l (γλ)^l δ_{t+l}, summed to the episode's end."""
    T, N = rewards.shape
    adv = np.zeros((T, N))
    for i in range(N):
        for t in range(T):
            total, weight = 0.0, 1.0
            for k in range(t, T):
                if terminated[k, i]:
                    v_next = 0.0
                elif truncated[k, i]:
                    v_next = final_values[k, i]
                elif k == T - 1:
                    v_next = last_values[i]
                else:
                    v_next = values[k + 1, i]
                total += weight * (rewards[k, i] + gamma * v_next - values[k, i])
                if terminated[k, i] or truncated[k, i]:
                    break
                weight *= gamma * lam
            adv[t, i] = total
    return adv


@settings(max_examples=60)
@given(
    T=st.integers(1, 12),
    N=st.integers(1, 4),
    gamma=st.floats(0.0, 1.0),
    lam=st.floats(0.0, 1.0),
    seed=st.integers(0, 2**31 - 1),
    p_term=st.floats(0.0, 0.4),
    p_trunc=st.floats(0.0, 0.4),
)
def test_vectorised_gae_matches_plain_loop(T, N, gamma, lam, seed, p_term, p_trunc) -> None:
    rng = np.random.default_rng(seed)
    rewards = rng.normal(size=(T, N))
    values = rng.normal(size=(T, N))
    last_values = rng.normal(size=N)
    final_values = rng.normal(size=(T, N))
    terminated = rng.random((T, N)) < p_term
    truncated = (rng.random((T, N)) < p_trunc) & ~terminated
    dones = terminated | truncated
    nv = next_values(values, last_values, final_values, dones)
    adv, targets = gae(rewards, values, nv, terminated, dones, gamma, lam)
    expected = gae_reference(rewards, values, last_values, final_values, terminated, truncated, gamma, lam)
    np.testing.assert_allclose(adv, expected, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(targets, expected + values, rtol=1e-9, atol=1e-9)


def test_gae_bootstraps_on_truncation_not_on_termination() -> None:
    r, v = np.zeros((1, 2)), np.zeros((1, 2))
    final = np.full((1, 2), 10.0)
    term = np.array([[True, False]])
    dones = np.array([[True, True]])
    adv, _ = gae(r, v, next_values(v, np.zeros(2), final, dones), term, dones, gamma=0.5, lam=1.0)
    assert adv[0, 0] == 0.0 and adv[0, 1] == 5.0


def test_next_values_batched_over_reward_and_cost() -> None:
    values = np.arange(2 * 3 * 2, dtype=float).reshape(2, 3, 2)
    dones = np.array([[False, True], [False, False], [False, False]])
    nv = next_values(values, np.full((2, 2), -1.0), np.full((2, 3, 2), 99.0), dones)
    np.testing.assert_array_equal(nv[:, 0, 0], values[:, 1, 0])
    np.testing.assert_array_equal(nv[:, 0, 1], [99.0, 99.0])
    np.testing.assert_array_equal(nv[:, 2], np.full((2, 2), -1.0))


# ----------------------------------------------------------------------------------------------------------------
# Policy: normalisation folded in, nn.Sequential view
# ----------------------------------------------------------------------------------------------------------------
def _policy_with_stats(seed: int = 0) -> GaussianPolicy:
    torch.manual_seed(seed)
    policy = GaussianPolicy(6, 3, hidden=(16, 8), action_low=[-1, -1, -1], action_high=[1, 1, 1])
    with torch.no_grad():
        for p in policy.mean_net.parameters():
            p.normal_(0.0, 0.7)  # make the mean large enough that the action clip matters
    rng = np.random.default_rng(seed)
    policy.set_obs_normalization(rng.normal(size=6) * 3, rng.uniform(0.1, 5.0, size=6))
    return policy


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_as_sequential_equals_pre_clip_mean_on_raw_observations(dtype: torch.dtype) -> None:
    policy = _policy_with_stats()
    seq = policy.as_sequential(dtype=dtype)
    assert isinstance(seq, torch.nn.Sequential)
    assert all(isinstance(m, (torch.nn.Linear, torch.nn.Tanh)) for m in seq)
    mu, sigma = policy.obs_norm.mean, policy.obs_norm.std
    obs = mu + sigma * torch.empty(512, 6).uniform_(-4, 4)  # raw obs, normalised inside the clip range
    with torch.no_grad():
        expected = policy.mean_action(obs)
        got = seq(obs.to(dtype)).float()
        deployed = policy(obs)
    torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-5)
    assert (expected.abs() > 1).any(), "test should exercise the action clip"
    torch.testing.assert_close(deployed, expected.clamp(-1, 1))
    np.testing.assert_allclose(policy.act(obs.numpy()), expected.clamp(-1, 1).numpy(), atol=1e-6)


def test_policy_normalises_raw_observations_with_clip() -> None:
    policy = _policy_with_stats()
    obs = policy.obs_norm.mean + policy.obs_norm.std * 50.0  # normalised value 50 → clipped to 10
    inside = policy.obs_norm.mean + policy.obs_norm.std * 10.0
    with torch.no_grad():
        torch.testing.assert_close(policy.mean_action(obs[None]), policy.mean_action(inside[None]))


# ----------------------------------------------------------------------------------------------------------------
# Artifacts
# ----------------------------------------------------------------------------------------------------------------
def _toy_policy() -> GaussianPolicy:
    torch.manual_seed(3)
    policy = GaussianPolicy(4, 2, action_low=[-1, -1], action_high=[1, 1])
    policy.set_obs_normalization(np.array([0.1, -0.2, 0.9, 0.0]), np.array([0.5, 0.4, 0.6, 0.3]))
    with torch.no_grad():
        policy.log_std.fill_(-0.3)
    return policy


def test_saved_and_reloaded_policy_acts_identically(tmp_path: Path) -> None:
    policy = _toy_policy()
    path = save_policy(policy, tmp_path / "expert", env=TOY, seed=3, steps=0, metrics={"x": 1.0})
    assert path.name == "expert.safetensors" and path.with_suffix(".json").is_file()
    card = json.loads(path.with_suffix(".json").read_text())
    for key in ("command", "seed", "git_revision", "wall_time_s", "steps", "metrics", "config", "architecture"):
        assert key in card
    assert card["machine"]["arch"] == platform.machine() and card["machine"]["cpu"]
    assert card["library_versions"]["torch"] == torch.__version__ and "pybullet" in card["library_versions"]
    loaded = load_policy(path, env=TOY)
    obs = np.random.default_rng(0).normal(size=(64, 4)).astype(np.float32)
    np.testing.assert_array_equal(loaded.act(obs), policy.act(obs))
    for name, tensor in policy.state_dict().items():
        assert torch.equal(loaded.state_dict()[name], tensor)
    m1 = evaluate(policy, TOY, episodes=3, seed=7)
    m2 = evaluate(loaded, TOY, episodes=3, seed=7)
    assert m1 == m2


def test_saved_and_reloaded_critics(tmp_path: Path) -> None:
    torch.manual_seed(0)
    v_r, v_c = ValueNet(4, (8, 8)), ValueNet(4, (8, 8))
    v_r.set_obs_normalization(np.ones(4), np.full(4, 2.0))
    path = save_critics(v_r, v_c, tmp_path / "critics", env=TOY)
    l_r, l_c = load_critics(path, env=TOY)
    obs = torch.randn(10, 4)
    with torch.no_grad():
        assert torch.equal(l_r(obs), v_r(obs)) and torch.equal(l_c(obs), v_c(obs))


class _Payload:
    """Unpickling this calls ``Path(marker).touch()``: the "code in a pickle" the loader must never run."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (Path(self.marker),))


def _check_payload_works(tmp_path: Path) -> None:
    probe = tmp_path / "probe_marker"
    pickle.loads(pickle.dumps(_Payload(str(probe))))
    assert probe.exists(), "sanity: the payload does create its marker when unpickled"


def test_pickle_with_code_is_refused_and_never_run(tmp_path: Path) -> None:
    _check_payload_works(tmp_path)
    path = save_policy(_toy_policy(), tmp_path / "policy", env=TOY)
    marker = tmp_path / "PWNED"
    path.write_bytes(pickle.dumps({"weights": _Payload(str(marker))}))
    with pytest.raises(ArtifactError, match="pickle") as info:
        load_policy(path)
    assert str(path) in str(info.value) and "re-run" in str(info.value)
    assert not marker.exists()
    torch.save({"w": _Payload(str(marker))}, path)  # torch.save: a zip around a pickle
    with pytest.raises(ArtifactError, match="torch.save"):
        load_policy(path)
    assert not marker.exists()


def test_truncated_file_is_refused(tmp_path: Path) -> None:
    path = save_policy(_toy_policy(), tmp_path / "policy", env=TOY)
    data = path.read_bytes()
    for cut in (3, 20, len(data) // 2, len(data) - 1):
        path.write_bytes(data[:cut])
        with pytest.raises(ArtifactError, match="truncated") as info:
            load_policy(path)
        assert str(path) in str(info.value) and "certify train expert" in str(info.value)


def test_missing_tampered_and_mismatched_artifacts(tmp_path: Path) -> None:
    with pytest.raises(ArtifactError, match="does not exist"):
        load_policy(tmp_path / "nothing.safetensors")
    path = save_policy(_toy_policy(), tmp_path / "policy", env=TOY)
    card_file = path.with_suffix(".json")
    card = json.loads(card_file.read_text())

    other = save_policy(GaussianPolicy(4, 2, hidden=(32,)), tmp_path / "other", env=TOY)
    path.write_bytes(other.read_bytes())  # valid safetensors, wrong weights
    with pytest.raises(ArtifactError, match="SHA-256"):
        load_policy(path)

    card["sha256"] = json.loads(other.with_suffix(".json").read_text())["sha256"]
    card_file.write_text(json.dumps(card))  # a card lying about the architecture
    with pytest.raises(ArtifactError, match="architecture is invalid|do not match the architecture"):
        load_policy(path)

    bad_obs = save_policy(GaussianPolicy(5, 2), tmp_path / "wide", env=TOY)
    with pytest.raises(ArtifactError, match="5-dim observations"):
        load_policy(bad_obs)
    with pytest.raises(ArtifactError, match="trained on"):
        load_policy(other, env="ant_velocity")

    card_file.unlink()
    path.write_bytes(other.read_bytes())
    with pytest.raises(ArtifactError, match="card"):
        load_policy(path)


def test_models_dir_is_in_the_package() -> None:
    d = models_dir("saferl/SafeAntVelocity-v0")
    assert d.parts[-3:] == ("certify", "models", "ant_velocity")


# ----------------------------------------------------------------------------------------------------------------
# Config
# ----------------------------------------------------------------------------------------------------------------
def test_config_defaults_and_validation() -> None:
    cfg = PPOLagConfig(env="ant_velocity")
    assert cfg.cost_limit == 20.0 and cfg.hidden == (64, 64)
    assert PPOLagConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    bad = {
        "num_envs": 0,
        "gamma": 1.5,
        "lagrangian": "sgd",
        "minibatch_size": 100,  # does not divide 4 * 512
        "total_steps": 10,
        "hidden": (),
        "lr": -1.0,
        "rollout_steps": 2.5,
    }
    for key, value in bad.items():
        with pytest.raises(ValueError, match=key):
            PPOLagConfig(env="ant_velocity", **{key: value})
    with pytest.raises(ValueError, match="info\\['cost'\\]"):
        PPOLagConfig(env="Pendulum-v1")  # no cost, so no default cost limit either
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.lr = 1.0  # type: ignore[misc]


# ----------------------------------------------------------------------------------------------------------------
# Training
# ----------------------------------------------------------------------------------------------------------------
def test_short_training_run_improves_the_return(tmp_path: Path) -> None:
    cfg = PPOLagConfig(
        env=TOY, total_steps=10240, num_envs=4, rollout_steps=128, minibatch_size=64, update_epochs=10, lr=1e-3,
        eval_episodes=10, seed=0,
    )  # fmt: skip
    torch.manual_seed(cfg.seed)  # the trainer's initial policy (same seed, same construction)
    initial = GaussianPolicy(4, 2, cfg.hidden, action_low=[-1, -1], action_high=[1, 1])
    before = evaluate(initial, TOY, episodes=10, seed=cfg.seed + 1_000_000)
    records: list[dict] = []
    result = train(cfg, tmp_path, progress=False, log=records.append)
    after = result["metrics"]
    assert after["return_mean"] > before["return_mean"] + 20.0, (before["return_mean"], after["return_mean"])
    assert after["cost_mean"] <= cfg.cost_limit
    assert len(records) == cfg.num_epochs and records[-1]["steps"] == cfg.num_epochs * cfg.batch_size
    assert {"ep_reward", "ep_cost", "lambda", "steps_per_s"} <= set(records[-1])
    lines = (tmp_path / "log.jsonl").read_text().splitlines()
    assert [json.loads(ln)["epoch"] for ln in lines] == list(range(1, cfg.num_epochs + 1))
    policy = load_policy(result["policy"], env=TOY)
    card = json.loads(Path(result["policy"]).with_suffix(".json").read_text())
    assert card["metrics"]["eval"]["return_mean"] == after["return_mean"]
    assert card["config"] == cfg.to_dict() and card["steps"] == result["steps"]
    assert evaluate(policy, TOY, episodes=10, seed=cfg.seed + 1_000_000)["return_mean"] == after["return_mean"]
    assert json.loads((tmp_path / "config.json").read_text()) == cfg.to_dict()


def test_critic_warmup_freezes_the_policy_and_trains_the_critics(tmp_path: Path) -> None:
    torch.manual_seed(1)
    start = GaussianPolicy(4, 2, (64, 64), action_low=[-1, -1], action_high=[1, 1], init_log_std=-0.5)
    init = save_policy(start, tmp_path / "start", env=TOY)
    frozen_critics0 = save_critics(ValueNet(4, (64, 64)), ValueNet(4, (64, 64)), tmp_path / "critics0", env=TOY)
    base = dict(env=TOY, total_steps=3 * 512, num_envs=4, rollout_steps=128, minibatch_size=64, eval_episodes=0,
                init_policy=str(init), init_critics=str(frozen_critics0), seed=0)
    frozen = train(PPOLagConfig(**base, critic_warmup_epochs=3, freeze_obs_norm=True), tmp_path / "frozen",
                   progress=False)
    moved = train(PPOLagConfig(**base, critic_warmup_epochs=2), tmp_path / "moved", progress=False)
    w0, w_frozen, w_moved = start.state_dict(), _final_weights(tmp_path / "frozen"), _final_weights(tmp_path / "moved")
    actor = [k for k in w0 if k.startswith("mean_net.") or k == "log_std"]
    # every epoch was warm-up and the statistics were frozen: the policy is the warm start, bit for bit
    assert all(torch.equal(w_frozen[k], w0[k]) for k in w0)
    # one real PPO epoch after the warm-up moves the actor; unfrozen statistics drift with the rollouts
    assert not all(torch.equal(w_moved[k], w0[k]) for k in actor)
    assert not torch.equal(w_moved["obs_norm.mean"], w0["obs_norm.mean"])
    v0_r, v0_c = load_critics(frozen_critics0, env=TOY)
    w_r, w_c = load_critics(frozen["critics"], env=TOY)
    obs = torch.randn(32, 4)
    with torch.no_grad():  # the critics did learn during the warm-up
        assert not torch.allclose(w_r(obs), v0_r(obs)) and not torch.allclose(w_c(obs), v0_c(obs))
    with pytest.raises(ValueError, match="critic_warmup_epochs"):
        PPOLagConfig(env=TOY, critic_warmup_epochs=-1)
    with pytest.raises(ValueError, match="freeze_obs_norm"):
        PPOLagConfig(env=TOY, freeze_obs_norm=True)  # nothing to keep without a warm start


class _Killed(Exception):
    pass


def _final_weights(out: Path) -> dict[str, torch.Tensor]:
    from safetensors.torch import load_file

    return load_file(out / "policy.safetensors")


def test_resume_from_checkpoint_reproduces_the_uninterrupted_run(tmp_path: Path) -> None:
    cfg = PPOLagConfig(
        env=TOY, total_steps=6 * 2 * 40, num_envs=2, rollout_steps=40, minibatch_size=20, update_epochs=2,
        checkpoint_every=2, eval_episodes=1, seed=5, lagrangian="pid", cost_limit=1.0,
    )  # fmt: skip
    train(cfg, tmp_path / "a", progress=False)

    def kill_at_epoch_3(record: dict) -> None:
        if record["epoch"] == 3:
            raise _Killed

    with pytest.raises(_Killed):
        train(cfg, tmp_path / "b", progress=False, log=kill_at_epoch_3)
    assert not (tmp_path / "b" / "policy.safetensors").exists()
    with pytest.raises(ValueError, match="different config"):
        train(dataclasses.replace(cfg, seed=6), tmp_path / "b", progress=False)
    resumed: list[dict] = []
    train(cfg, tmp_path / "b", progress=False, log=resumed.append)
    assert [r["epoch"] for r in resumed] == [3, 4, 5, 6]  # resumed from the epoch-2 checkpoint

    wa, wb = _final_weights(tmp_path / "a"), _final_weights(tmp_path / "b")
    assert wa.keys() == wb.keys()
    for name in wa:
        assert torch.equal(wa[name], wb[name]), name
    keys = ("epoch", "steps", "ep_reward", "ep_cost", "lambda", "pg_loss", "v_loss_r", "v_loss_c")
    log_a = [json.loads(ln) for ln in (tmp_path / "a" / "log.jsonl").read_text().splitlines()]
    log_b = [json.loads(ln) for ln in (tmp_path / "b" / "log.jsonl").read_text().splitlines()]
    assert [{k: r[k] for k in keys} for r in log_a] == [{k: r[k] for k in keys} for r in log_b]


def test_recorded_command_reproduces_the_run(tmp_path: Path) -> None:
    import shlex
    import subprocess
    import sys

    cfg = PPOLagConfig(env=TOY, total_steps=128, num_envs=2, rollout_steps=64, minibatch_size=32, update_epochs=1,
                       eval_episodes=1, hidden=(8,), env_kwargs={"max_episode_steps": 20})  # fmt: skip
    command = config_to_command(cfg, tmp_path / "a")
    argv = shlex.split(command)
    assert argv[:2] == ["python", "-c"] and "hidden=(8,)" in argv[2] and "total_steps=128" in argv[2]
    assert "lr=" not in argv[2], "only non-default fields are written"
    done = subprocess.run([sys.executable, *argv[1:]], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert PPOLagConfig.from_json(tmp_path / "a" / "config.json") == cfg
    train(cfg, tmp_path / "b", progress=False)
    assert _final_weights(tmp_path / "a").keys() == _final_weights(tmp_path / "b").keys()
    assert all(torch.equal(v, _final_weights(tmp_path / "b")[k]) for k, v in _final_weights(tmp_path / "a").items())
    card = json.loads((tmp_path / "b" / "policy.json").read_text())
    assert card["command"] == config_to_command(cfg, tmp_path / "b")


def test_there_is_one_training_command_line() -> None:
    import icrl.rl.ppo_lagrangian as ppo

    assert not hasattr(ppo, "main"), "training's one CLI is `certify train expert`"


@pytest.mark.parametrize("env", ["ant_velocity", "ball_run", "ball_circle"])
def test_registry_env_smoke_with_truncated_episodes(tmp_path: Path, env: str) -> None:
    from envs import get_spec

    cfg = PPOLagConfig(
        env=env, env_kwargs={"max_episode_steps": 25}, total_steps=2 * 64, num_envs=2, rollout_steps=64,
        minibatch_size=64, update_epochs=1, eval_episodes=1,
    )  # fmt: skip
    assert cfg.cost_limit == get_spec(env).cost_limit
    records: list[dict] = []
    result = train(cfg, tmp_path, progress=False, log=records.append)
    assert sum(r["episodes"] for r in records) >= 4  # 25-step episodes finished (or fell) and were reset
    policy = load_policy(result["policy"], env=env)
    assert (policy.obs_dim, policy.act_dim) == (get_spec(env).obs_dim, get_spec(env).act_dim)
    assert result["metrics"]["length_mean"] <= 25


def test_env_without_cost_is_rejected(tmp_path: Path) -> None:
    cfg = PPOLagConfig(env="Pendulum-v1", cost_limit=1.0, total_steps=64, num_envs=1, rollout_steps=64,
                       minibatch_size=64, eval_episodes=0)  # fmt: skip
    with pytest.raises(ValueError, match="info\\['cost'\\]"):
        train(cfg, tmp_path, progress=False)


def test_training_does_not_leak_thread_setting(tmp_path: Path) -> None:
    before = torch.get_num_threads()
    cfg = PPOLagConfig(env=TOY, total_steps=64, num_envs=1, rollout_steps=64, minibatch_size=64, eval_episodes=0)
    train(cfg, tmp_path, progress=False)
    assert torch.get_num_threads() == before
    assert os.path.exists(tmp_path / "checkpoint.safetensors")


def test_ship_artifact_copies_a_checked_policy(tmp_path: Path) -> None:
    from certify.app.store import ship_artifact

    src = save_policy(_toy_policy(), tmp_path / "run" / "policy", env=TOY)
    dest = ship_artifact(src, TOY, dest_dir=tmp_path / "models")
    assert dest == tmp_path / "models" / "expert.safetensors"
    assert json.loads(dest.with_suffix(".json").read_text())["weights_file"] == "expert.safetensors"
    obs = np.zeros((1, 4), dtype=np.float32)
    np.testing.assert_array_equal(load_policy(dest).act(obs), _toy_policy().act(obs))
    with pytest.raises(ArtifactError, match="belongs to env"):
        ship_artifact(src, "ball_run", dest_dir=tmp_path / "models")


def test_card_evaluation_is_reproduced_exactly_by_certify_evaluate(tmp_path: Path) -> None:
    """Evaluation has one home (icrl.rl.rollout): the card's numbers are what `certify evaluate` prints."""
    from certify.app import store
    from certify.app.pipeline import evaluate_policy

    cfg = PPOLagConfig(env="ant_velocity", env_kwargs={"max_episode_steps": 40}, total_steps=2 * 64, num_envs=2,
                       rollout_steps=64, minibatch_size=64, update_epochs=1, eval_episodes=3, seed=4)  # fmt: skip
    result = train(cfg, tmp_path / "run", progress=False)
    card = json.loads(Path(result["policy"]).with_suffix(".json").read_text())["metrics"]["eval"]
    store.save_role(load_policy(result["policy"], env="ant_velocity"), "ant_velocity", "expert", root=tmp_path)
    again = evaluate(load_policy(result["policy"], env="ant_velocity"), "ant_velocity", episodes=3,
                     seed=card["seed"], env_kwargs={"max_episode_steps": 40})
    assert again["returns"] == card["returns"] and again["costs"] == card["costs"]
    # and the CLI's evaluator is the same loop: on full-length episodes both give identical returns
    full = evaluate(load_policy(result["policy"], env="ant_velocity"), "ant_velocity", episodes=2, seed=card["seed"])
    cli = evaluate_policy("ant_velocity", "expert", episodes=2, seed=card["seed"], models=tmp_path)
    assert cli["return_mean"] == full["return_mean"] and cli["cost_mean"] == full["cost_mean"]


def test_card_evaluation_runs_on_eval_env_kwargs_not_the_training_aid(tmp_path: Path) -> None:
    """With ``eval_env_kwargs={}`` the card reports the env as registered, not the shaped training reward."""
    kwargs = {"max_episode_steps": 30}
    cfg = PPOLagConfig(env="ant_position", env_kwargs={**kwargs, "progress_heading": 3.0}, eval_env_kwargs=kwargs,
                       total_steps=64, num_envs=1, rollout_steps=64, minibatch_size=64, update_epochs=1,
                       eval_episodes=2, seed=2)  # fmt: skip
    result = train(cfg, tmp_path / "run", progress=False)
    card = json.loads(Path(result["policy"]).with_suffix(".json").read_text())["metrics"]["eval"]
    policy = load_policy(result["policy"], env="ant_position")
    plain = evaluate(policy, "ant_position", episodes=2, seed=card["seed"], env_kwargs=kwargs)
    aided = evaluate(policy, "ant_position", episodes=2, seed=card["seed"], env_kwargs=cfg.env_kwargs)
    assert card["returns"] == plain["returns"] and card["returns"] != aided["returns"]
    with pytest.raises(ValueError, match="eval_env_kwargs"):
        PPOLagConfig(env="ant_position", eval_env_kwargs=[1])  # type: ignore[arg-type]
