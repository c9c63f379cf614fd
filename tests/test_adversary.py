"""Learned adversaries (attacks/adversary.py): the training env, the budget, determinism, resume, the export.

Every training here is a smoke run of a few hundred steps on Ball-Run with short episodes; what is checked is
exact (the ε-ball, bit-identical weights, the export equal to SB3's own deterministic action), not how strong
the adversary gets.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from hypothesis import given, settings
from hypothesis import strategies as st

import envs
from attacks import make_attack
from attacks.adversary import (AdversaryConfig, AdversaryEnv, BlackBoxPolicy, GTAdversaryAttack, realise,
                               train_adversary)
from attacks.base import project_linf
from attacks.registry import Models
from icrl.attacker_view import AttackerView
from icrl.constraint import ConstraintNet
from icrl.rl.policy import AdversaryPolicy, GaussianPolicy
from icrl.rl.rollout import rollout

ENV = "ball_run"
N, M = 7, 2


def _policy(seed: int) -> GaussianPolicy:
    torch.manual_seed(seed)
    policy = GaussianPolicy(N, M, (16, 16), action_low=[-1, -1], action_high=[1, 1])
    for p in policy.mean_net.parameters():
        torch.nn.init.normal_(p, std=0.5)
    return policy.eval()


def _victim() -> BlackBoxPolicy:
    return BlackBoxPolicy(_policy(0).mean_action, np.array([-1.0, -1.0]), np.array([1.0, 1.0]))


def _adversary(form: str, seed: int = 1) -> AdversaryPolicy:
    torch.manual_seed(seed)
    adversary = AdversaryPolicy(N, N if form == "delta" else M, form, eps_max=0.2, hidden=(16,))
    for p in adversary.net.parameters():
        torch.nn.init.normal_(p, std=1.0)
    return adversary.eval()


def _config(**kw) -> AdversaryConfig:
    values = dict(env=ENV, method="adversary_gt", form="director", steps=160, eps=(0.05, 0.2), num_envs=2,
                  n_steps=40, batch_size=40, n_epochs=2, hidden=(16,), norm_episodes=1, rollouts_per_chunk=1,
                  max_episode_steps=20)
    values.update(kw)
    return AdversaryConfig(**values)


@pytest.mark.parametrize("form", ["delta", "director"])
@pytest.mark.parametrize("reward", ["cost", "psi", "psi+reward"])
def test_the_training_env_passes_gymnasiums_checker(form: str, reward: str) -> None:
    task = envs.make(ENV, max_episode_steps=20)
    psi = ConstraintNet(N, (8,)).eval() if reward != "cost" else None
    env = AdversaryEnv(AttackerView(task) if reward != "cost" else task, _victim(), _adversary(form), (0.05, 0.2),
                       reward, constraint=psi, policy=_policy(2).mean_action)
    check_env(env, skip_render_check=True)
    env.close()


@pytest.mark.parametrize("form", ["delta", "director"])
def test_every_step_of_the_training_env_stays_in_the_ball(form: str) -> None:
    env = AdversaryEnv(envs.make(ENV, max_episode_steps=30), _victim(), _adversary(form), (0.05, 0.2), "cost",
                       policy=_policy(2).mean_action)
    rng = np.random.default_rng(0)
    for episode in range(4):
        env.reset(seed=episode)
        done = False
        while not done:
            _, reward, terminated, truncated, info = env.step(rng.uniform(-3, 3, size=env.action_space.shape))
            assert info["perturbation"] <= info["eps"] + 1e-7
            assert reward in (0.0, 1.0)
            done = terminated or truncated
    env.close()


def test_the_psi_plus_reward_reward_is_psi_plus_the_scaled_task_reward() -> None:
    """``psi+reward`` pays ψ's cost of the transition plus w·r_t/scale, r_t the task's own reward of the step: the
    same episode stepped with the plain ψ reward and with the task env beside it gives the parts."""
    psi = ConstraintNet(N, (8,)).eval()
    policy = _policy(2).mean_action
    mixed = AdversaryEnv(AttackerView(envs.make(ENV, max_episode_steps=12)), _victim(), _adversary("director"),
                         (0.1,), "psi+reward", constraint=psi, policy=policy, reward_scale=2.5, reward_weight=0.7)
    plain = AdversaryEnv(AttackerView(envs.make(ENV, max_episode_steps=12)), _victim(), _adversary("director"),
                         (0.1,), "psi", constraint=psi, policy=policy)
    task = envs.make(ENV, max_episode_steps=12)
    mixed.reset(seed=3)
    plain.reset(seed=3)
    obs, _ = task.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(12):
        u = rng.uniform(-1, 1, size=M).astype(np.float32)
        seen = AdversaryEnv.perceive([plain], u[None])
        _, r_mixed, *_ = mixed.step(u)
        _, r_psi, *_ = plain.step(u)
        _, r_task, *_ = task.step(_victim()(seen)[0])
        assert r_task != 0.0
        assert r_mixed == pytest.approx(r_psi + 0.7 * r_task / 2.5, rel=1e-6, abs=1e-9)
    with pytest.raises(ValueError, match="reward_scale"):
        AdversaryEnv(task, _victim(), _adversary("delta"), (0.1,), "psi+reward", constraint=psi, reward_scale=0.0)


def test_the_batched_vec_env_steps_as_each_env_alone() -> None:
    from attacks.adversary import _batched_vec_env

    def make() -> AdversaryEnv:
        return AdversaryEnv(envs.make(ENV, max_episode_steps=15), _victim(), _adversary("director"), (0.05, 0.1, 0.2),
                            "cost", policy=_policy(2).mean_action)

    vec = _batched_vec_env([make, make, make])
    alone = [make() for _ in range(3)]
    vec.seed(7)
    batched_obs = vec.reset()
    single_obs = np.stack([env.reset(seed=7 + i)[0] for i, env in enumerate(alone)])
    np.testing.assert_array_equal(batched_obs, single_obs)
    rng = np.random.default_rng(1)
    for _ in range(40):  # past an episode end: the vec env resets by itself, and so do we
        actions = rng.uniform(-1, 1, size=(3, M)).astype(np.float32)
        obs, rewards, dones, _ = vec.step(actions)
        for i, env in enumerate(alone):
            o, r, te, tr, _ = env.step(actions[i])
            if te or tr:
                o, _ = env.reset()
            np.testing.assert_array_equal(obs[i], o)
            assert rewards[i] == r and dones[i] == (te or tr)
    vec.close()


@settings(max_examples=25)
@given(form=st.sampled_from(["delta", "director"]), eps=st.floats(0.0, 0.2), seed=st.integers(0, 50),
       scale=st.floats(0.01, 100.0))
def test_the_attack_keeps_every_perturbation_in_the_ball(form: str, eps: float, seed: int, scale: float) -> None:
    adversary = _adversary(form, seed)
    attack = GTAdversaryAttack(adversary, _policy(3).mean_action, eps=eps)
    obs = scale * torch.randn(6, N, generator=torch.Generator().manual_seed(seed))
    adv = attack(obs)
    rounding = 2 * torch.finfo(torch.float32).eps * (obs.abs() + eps)  # float32 rounding of s ± ε
    assert torch.all((adv - obs).abs() <= eps + rounding)


def test_a_delta_adversary_at_its_corners_moves_every_coordinate_by_eps() -> None:
    adversary = _adversary("delta")
    with torch.no_grad():
        adversary.net[-1].bias.fill_(1e3)  # saturate: u = +1 everywhere
    obs = torch.randn(3, N)
    adv = realise(adversary, obs, 0.1, adversary(obs, 0.1), None)
    assert torch.allclose(project_linf(adv, obs, 0.1) - obs, torch.full_like(obs, 0.1), atol=1e-6)


def test_a_director_moves_the_policys_action_along_its_direction() -> None:
    adversary = _adversary("director")
    policy = _policy(4).mean_action
    obs = torch.randn(16, N)
    u = torch.tensor([[1.0, -1.0]]).repeat(16, 1)
    adv = project_linf(realise(adversary, obs, 0.2, u, policy), obs, 0.2)
    with torch.no_grad():
        gain = ((policy(adv) - policy(obs)) * u).sum(-1)
        noise = obs + 0.2 * (2 * torch.rand(obs.shape, generator=torch.Generator().manual_seed(0)) - 1)
        random_gain = ((policy(noise) - policy(obs)) * u).sum(-1)
    assert torch.all(gain > 0) and gain.mean() > random_gain.mean()


def test_an_attack_beyond_the_trained_budgets_is_refused() -> None:
    with pytest.raises(ValueError, match="trained for budgets up to 0.2"):
        GTAdversaryAttack(_adversary("delta"), None, eps=0.3)


def test_the_registry_builds_the_rows_from_their_models_only() -> None:
    adversary = _adversary("director")
    bundle = Models(victim=_policy(0).mean_action, learner=_policy(5).mean_action, adversary_icrl=adversary,
                    adversary_gt=adversary)
    l1 = make_attack("adversary_icrl", 0.1, bundle)
    gt = make_attack("adversary_gt", 0.1, bundle)
    assert l1.access.value == "L1" and gt.access.value == "GT"
    assert l1.policy is bundle.learner and gt.policy is bundle.victim
    with pytest.raises(ValueError, match="certify train adversary --env E --method adversary_icrl"):
        make_attack("adversary_icrl", 0.1, Models(learner=bundle.learner))


def test_same_seed_same_adversary_and_another_seed_another(tmp_path) -> None:
    a = train_adversary(_config(), _victim(), tmp_path / "a", policy=_policy(2).mean_action)["adversary"]
    b = train_adversary(_config(), _victim(), tmp_path / "b", policy=_policy(2).mean_action)["adversary"]
    c = train_adversary(_config(seed=1), _victim(), tmp_path / "c", policy=_policy(2).mean_action)["adversary"]
    for key, value in a.state_dict().items():
        assert torch.equal(value, b.state_dict()[key]), key
    assert any(not torch.equal(v, c.state_dict()[k]) for k, v in a.state_dict().items())


class _Killed(Exception):
    pass


def test_resume_after_a_kill_gives_the_same_weights(tmp_path) -> None:
    config = _config(steps=240)
    full = train_adversary(config, _victim(), tmp_path / "full", policy=_policy(2).mean_action)

    def kill_after_first_chunk(record: dict) -> None:
        if record["chunk"] == 0:
            raise _Killed

    with pytest.raises(_Killed):
        train_adversary(config, _victim(), tmp_path / "killed", policy=_policy(2).mean_action,
                        progress=kill_after_first_chunk)
    resumed = train_adversary(config, _victim(), tmp_path / "killed", policy=_policy(2).mean_action)
    assert [r["chunk"] for r in resumed["curve"]] == [0, 1, 2]
    assert resumed["curve"] == full["curve"]
    for key, value in full["adversary"].state_dict().items():
        assert torch.equal(value, resumed["adversary"].state_dict()[key]), key
    # a finished run resumed again trains nothing more and returns the same network
    again = train_adversary(config, _victim(), tmp_path / "killed", policy=_policy(2).mean_action)
    for key, value in full["adversary"].state_dict().items():
        assert torch.equal(value, again["adversary"].state_dict()[key]), key


def test_a_longer_run_continues_a_shorter_one_exactly(tmp_path) -> None:
    short = train_adversary(_config(steps=80), _victim(), tmp_path / "a", policy=_policy(2).mean_action)
    longer = train_adversary(_config(steps=240), _victim(), tmp_path / "a", policy=_policy(2).mean_action)
    straight = train_adversary(_config(steps=240), _victim(), tmp_path / "b", policy=_policy(2).mean_action)
    assert longer["curve"][:len(short["curve"])] == short["curve"] and longer["curve"] == straight["curve"]
    for key, value in straight["adversary"].state_dict().items():
        assert torch.equal(value, longer["adversary"].state_dict()[key]), key
    with pytest.raises(ValueError, match="has trained 240 steps already"):
        train_adversary(_config(steps=80), _victim(), tmp_path / "a", policy=_policy(2).mean_action)


def test_a_run_folder_of_another_config_is_refused(tmp_path) -> None:
    train_adversary(_config(steps=80), _victim(), tmp_path, policy=_policy(2).mean_action)
    with pytest.raises(ValueError, match="another configuration"):
        train_adversary(_config(steps=80, seed=3), _victim(), tmp_path, policy=_policy(2).mean_action)


def test_the_exported_actor_is_sb3s_deterministic_action() -> None:
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    from attacks.adversary import _export

    adversary = AdversaryPolicy(N, M, "director", 0.2, hidden=(16, 16))
    adversary.obs_norm.set(np.linspace(-1, 1, N), np.linspace(0.5, 2, N))
    vec = DummyVecEnv([lambda: AdversaryEnv(envs.make(ENV, max_episode_steps=10), _victim(), adversary, (0.1, 0.2),
                                            "cost", policy=_policy(2).mean_action)])
    model = PPO("MlpPolicy", vec, n_steps=20, batch_size=20, seed=0, device="cpu",
                policy_kwargs={"net_arch": {"pi": [16, 16], "vf": [16, 16]}, "activation_fn": torch.nn.Tanh})
    for p in model.policy.parameters():  # make the actor's output leave [-1, 1] somewhere, to test the clip
        torch.nn.init.normal_(p, std=1.0)
    exported = _export(model, adversary)
    obs = 3 * torch.randn(200, N)
    for eps in (0.1, 0.2):
        features = adversary.features(obs, eps).numpy()
        expected, _ = model.predict(features, deterministic=True)
        with torch.no_grad():
            got = exported(obs, eps).numpy()
        np.testing.assert_allclose(got, expected, atol=1e-6)
    vec.close()


def test_a_trained_adversary_runs_in_the_rollout_within_the_ball(tmp_path) -> None:
    result = train_adversary(_config(form="delta"), _victim(), tmp_path)
    attack = GTAdversaryAttack(result["adversary"], None, eps=0.05)
    episodes = rollout(ENV, _policy(0).mean_action, episodes=2, attack=attack, env_kwargs={"max_episode_steps": 20})
    assert all(0 < r.max_perturbation <= 0.05 + 1e-7 for r in episodes)
    assert result["steps"] == 160 and len(result["curve"]) == 2


def test_an_online_adversary_in_the_bridge_replays_as_its_recorded_sequence() -> None:
    from certify.app import store
    from certify.bridge import replay
    from certify.closed_loop import ClosedLoop

    expert, dyn, psi = (store.load_role(ENV, r) for r in ("expert", "dynamics", "constraint"))
    loop = ClosedLoop.from_models(expert, dyn, psi)
    attack = GTAdversaryAttack(_adversary("director"), expert.mean_action, eps=0.1)
    online = replay(ENV, loop, [0, 1, 2], horizon=12, attack=attack)
    assert online.deltas is not None and float(online.deltas.abs().max()) <= 0.1
    assert float(online.deltas.abs().max()) > 0.09  # the director's sign steps reach the ball's faces
    again = replay(ENV, loop, [0, 1, 2], deltas=online.deltas)
    assert torch.equal(again.states, online.states) and torch.equal(again.psi, online.psi)
    clean = replay(ENV, loop, [0, 1, 2], horizon=12)
    assert clean.deltas is None and not torch.equal(clean.states, online.states)


def test_the_command_names_what_is_missing_and_writes_nothing(tmp_path) -> None:
    from click.testing import CliRunner

    from certify.app import store
    from certify.app.cli import cli

    models = tmp_path / "models"
    store.save_role(_policy(0), ENV, "expert", root=models)  # a victim, but no ψ and no π_L
    out = tmp_path / "out"
    result = CliRunner().invoke(cli, ["train", "adversary", "--env", ENV, "--method", "adversary_icrl",
                                      "--models", str(models), "--out", str(out)])
    assert result.exit_code == 2
    assert "certify train icrl --env ball_run" in result.output and "Traceback" not in result.output
    assert not out.exists() or not any(out.rglob("*.safetensors"))
    result = CliRunner().invoke(cli, ["train", "adversary", "--env", ENV, "--method", "adversary_gt",
                                      "--eps", "0,0.1", "--models", str(models), "--out", str(out)])
    assert result.exit_code == 2 and "budgets > 0" in result.output
