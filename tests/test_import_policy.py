"""`certify import-policy`: SB3 zips and plain state dicts become experts whose actions equal the source's.

The SB3 policies are trained here, for a few thousand steps on gymnasium's Pendulum-v1 (seconds), and compared
with SB3's own ``model.predict(obs, deterministic=True)``.
"""

from __future__ import annotations

import hashlib
import json
import pickle
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import safetensors.torch
import torch
from click.testing import CliRunner
from torch import nn

import envs
from certify.certificate import CertificateConfig, certify_loop
from certify.app.cli import cli
from certify.closed_loop import ClosedLoop
from certify.lipschitz import extract_network, to_torch
from certify.app.store import load_role
from icrl.constraint import ConstraintNet
from icrl.dynamics import DynamicsModel
from icrl.rl.policy import GaussianPolicy

sb3 = pytest.importorskip("stable_baselines3")

#: The worked example's env: gymnasium's Pendulum (the SB3 policies are trained on Pendulum-v1) with a cost.
ENV = "examples.pendulum_cost:PendulumWithCost"
TRAIN_ENV = "Pendulum-v1"


def _obs_batch(n: int = 256, seed: int = 0) -> np.ndarray:
    """Pendulum observations (cos θ, sin θ, θ̇), a little beyond the box so that the action clip is exercised."""
    rng = np.random.default_rng(seed)
    theta = rng.uniform(-np.pi, np.pi, n)
    return np.stack([np.cos(theta), np.sin(theta), rng.uniform(-9, 9, n)], axis=1).astype(np.float32)


def _import(*args: str) -> Any:
    result = CliRunner().invoke(cli, ["import-policy", *args, "--json"])
    return result


def _imported(tmp_path: Path, source: Path, *extra: str) -> GaussianPolicy:
    models = tmp_path / f"models_{source.stem}"
    result = _import(str(source), "--env", ENV, "--models", str(models), *extra)
    assert result.exit_code == 0, result.stderr
    out = json.loads(result.stdout)
    card = json.loads((models / "expert.json").read_text())
    assert card["source_sha256"] == hashlib.sha256(source.read_bytes()).hexdigest()
    assert card["env"] == ENV and out["path"] == str(models / "expert.safetensors")
    return load_role(ENV, "expert", models)  # with every check of icrl.rl.artifacts


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, Any]]:
    """PPO (2048 steps), SAC and TD3 (600 steps each) on Pendulum, saved as zips."""
    root = tmp_path_factory.mktemp("sb3")
    models = {
        "ppo": sb3.PPO("MlpPolicy", TRAIN_ENV, n_steps=512, batch_size=128, n_epochs=2, seed=0, device="cpu"),
        "sac": sb3.SAC("MlpPolicy", TRAIN_ENV, learning_starts=200, seed=0, device="cpu",
                       policy_kwargs={"net_arch": [64, 64]}),
        "td3": sb3.TD3("MlpPolicy", TRAIN_ENV, learning_starts=200, seed=0, device="cpu",
                       policy_kwargs={"net_arch": [64, 48]}),
    }
    steps = {"ppo": 2048, "sac": 600, "td3": 600}
    out = {}
    for name, model in models.items():
        model.learn(steps[name])
        model.save(root / f"{name}.zip")
        out[name] = (root / f"{name}.zip", model)
    return out


@pytest.mark.parametrize("algo", ["ppo", "sac", "td3"])
def test_imported_actions_equal_sb3_predict(trained: dict[str, tuple[Path, Any]], tmp_path: Path, algo: str) -> None:
    path, model = trained[algo]
    policy = _imported(tmp_path, path)
    obs = _obs_batch()
    expected, _ = model.predict(obs, deterministic=True)
    np.testing.assert_allclose(policy.act(obs), expected, atol=1e-5, rtol=0)
    assert policy.squash == ("none" if algo == "ppo" else "tanh")


def test_vecnormalize_statistics_are_folded_in(tmp_path: Path) -> None:
    """PPO trained on a VecNormalize'd env: the exported mean/var (npz and JSON) make the imported policy take raw
    observations, equal to SB3's predict on VecNormalize's normalised observations."""
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    venv = VecNormalize(make_vec_env(TRAIN_ENV, n_envs=1, seed=0), clip_obs=5.0)
    model = sb3.PPO("MlpPolicy", venv, n_steps=512, batch_size=128, n_epochs=1, seed=0, device="cpu")
    model.learn(1024)
    model.save(tmp_path / "ppo_norm.zip")
    vn = venv
    np.savez(tmp_path / "norm.npz", mean=vn.obs_rms.mean, var=vn.obs_rms.var, clip=vn.clip_obs, epsilon=vn.epsilon)
    (tmp_path / "norm.json").write_text(json.dumps({"mean": vn.obs_rms.mean.tolist(), "var": vn.obs_rms.var.tolist(),
                                                    "clip": vn.clip_obs, "epsilon": vn.epsilon}))
    obs = _obs_batch(seed=1)
    expected, _ = model.predict(vn.normalize_obs(obs), deterministic=True)
    assert np.ptp(vn.obs_rms.mean) > 0  # the statistics are not the identity, so the test can tell
    for norm in ("norm.npz", "norm.json"):
        policy = _imported(tmp_path / norm.replace(".", "_"), tmp_path / "ppo_norm.zip", "--obs-norm",
                           str(tmp_path / norm))
        np.testing.assert_allclose(policy.act(obs), expected, atol=1e-5, rtol=0)
    plain = _imported(tmp_path / "plain", tmp_path / "ppo_norm.zip")  # without the statistics: another policy
    assert np.abs(plain.act(obs) - expected).max() > 1e-3


class _Sentinel:
    """Unpickling this creates the file ``path`` (``open(path, "w")``): proof that a pickle was loaded."""

    def __init__(self, path: Path) -> None:
        self.path = str(path)

    def __reduce__(self) -> tuple[Any, tuple[str, str]]:
        return (open, (self.path, "w"))


def test_a_pickle_is_refused_without_being_loaded(trained: dict[str, tuple[Path, Any]], tmp_path: Path) -> None:
    control, sentinel = tmp_path / "control", tmp_path / "sentinel"
    pickle.loads(pickle.dumps(_Sentinel(control))).close()
    assert control.exists()  # the mechanism works: loading this pickle would create the file
    for name in ("vecnormalize.pkl", "norm.npz", "norm.json"):  # a pickle under any name is refused
        bad = tmp_path / name
        bad.write_bytes(pickle.dumps(_Sentinel(sentinel)))
        result = _import(str(trained["ppo"][0]), "--env", ENV, "--models", str(tmp_path / "m"), "--obs-norm", str(bad))
        assert result.exit_code == 2
        assert "np.savez('norm.npz', mean=vn.obs_rms.mean, var=vn.obs_rms.var" in result.stderr
        assert "refusing" in result.stderr
    arch = tmp_path / "arch.json"
    arch.write_text(json.dumps({"layers": ["0", "2"], "hidden": [8], "activation": "tanh"}))
    for name in ("policy.pkl", "policy.pt"):  # and as a policy
        bad = tmp_path / name
        bad.write_bytes(pickle.dumps(_Sentinel(sentinel)))
        result = _import(str(bad), "--env", ENV, "--models", str(tmp_path / "m"), "--arch", str(arch))
        assert result.exit_code == 2 and "pickle" in result.stderr, result.stderr
    assert not sentinel.exists()
    assert not (tmp_path / "m").exists()  # nothing written


def _torch_policy(seed: int = 0) -> nn.Sequential:
    torch.manual_seed(seed)
    return nn.Sequential(nn.Linear(3, 32), nn.Tanh(), nn.Linear(32, 16), nn.Tanh(), nn.Linear(16, 1))


@pytest.mark.parametrize(("fmt", "squash"), [("pt", "none"), ("safetensors", "tanh")])
def test_state_dict_and_architecture_round_trip(tmp_path: Path, fmt: str, squash: str) -> None:
    net = _torch_policy()
    state = {f"actor.{k}": v for k, v in net.state_dict().items()}
    state["critic.weight"] = torch.zeros(1, 3)  # unrelated tensors are ignored
    source = tmp_path / f"policy.{fmt}"
    if fmt == "pt":
        torch.save(state, source)
    else:
        safetensors.torch.save_file(state, source)
    mean, std = np.array([0.1, -0.2, 0.5]), np.array([0.7, 0.6, 3.0])
    arch = {"layers": ["actor.0", "actor.2", "actor.4"], "hidden": [32, 16], "activation": "tanh", "squash": squash,
            "obs_normalization": {"mean": mean.tolist(), "std": std.tolist(), "clip": 5.0}}
    (tmp_path / "arch.json").write_text(json.dumps(arch))
    policy = _imported(tmp_path, source, "--arch", str(tmp_path / "arch.json"))
    obs = torch.as_tensor(_obs_batch())
    with torch.no_grad():
        u = net(((obs - torch.as_tensor(mean, dtype=torch.float32)) / torch.as_tensor(std, dtype=torch.float32))
                .clamp(-5, 5))
        expected = 2.0 * torch.tanh(u) if squash == "tanh" else u.clamp(-2.0, 2.0)  # Pendulum's box is [-2, 2]
    np.testing.assert_allclose(policy.act(obs.numpy()), expected.numpy(), atol=1e-5, rtol=0)


def _write_arch(tmp_path: Path, **changes: Any) -> Path:
    net = _torch_policy()
    torch.save(net.state_dict(), tmp_path / "policy.pt")
    arch: dict[str, Any] = {"layers": ["0", "2", "4"], "hidden": [32, 16], "activation": "tanh"}
    arch.update(changes)
    for key in [k for k, v in changes.items() if v is None]:
        del arch[key]
    path = tmp_path / "arch.json"
    path.write_text(json.dumps(arch))
    return path


@pytest.mark.parametrize(("changes", "message"), [
    ({"activaton": "tanh"}, "unknown key(s) ['activaton']"),
    ({"hidden": None}, "missing hidden"),
    ({"hidden": [32, 8]}, "'hidden' says [32, 8] but the weights have hidden sizes [32, 16]"),
    ({"activation": "gelu"}, "'activation' must be one of ['relu', 'tanh']"),
    ({"layers": ["0", "2", "6"]}, "layer '6' needs tensors 6.weight and 6.bias"),
    ({"layers": ["2", "0", "4"], "hidden": [16, 32]}, "layer 2 takes 32 inputs but the env's observation size is 3"),
    ({"squash": "sigmoid"}, "'squash' must be one of ['none', 'tanh']"),
    ({"action_low": [-1.0]}, "give both 'action_low' and 'action_high'"),
    ({"obs_normalization": {"mean": [0, 0, 0]}}, "needs 'mean' and exactly one of 'var' or 'std'"),
])
def test_a_malformed_architecture_gets_the_documented_error(tmp_path: Path, changes: dict[str, Any],
                                                            message: str) -> None:
    arch = _write_arch(tmp_path, **changes)
    result = _import(str(tmp_path / "policy.pt"), "--env", ENV, "--models", str(tmp_path / "m"), "--arch", str(arch))
    assert result.exit_code == 2, result.output
    assert message in result.stderr, result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "m").exists()


def test_the_documented_example_architecture_is_valid(tmp_path: Path) -> None:
    """docs/import.md's example JSON is accepted as printed."""
    text = (Path(__file__).resolve().parents[1] / "docs" / "import.md").read_text()
    example = json.loads(text.split("```json\n", 1)[1].split("```", 1)[0])
    net = _torch_policy()
    torch.save({f"pi.{k}": v for k, v in net.state_dict().items()}, tmp_path / "policy.pt")
    example.update(layers=["pi.0", "pi.2", "pi.4"], hidden=[32, 16])  # the example's sizes are the reader's
    (tmp_path / "arch.json").write_text(json.dumps(example))
    _imported(tmp_path, tmp_path / "policy.pt", "--arch", str(tmp_path / "arch.json"))


def test_a_registry_env_is_checked_and_an_expert_is_not_overwritten(trained: dict[str, tuple[Path, Any]],
                                                                     tmp_path: Path) -> None:
    path = trained["sac"][0]
    result = _import(str(path), "--env", "ball_run", "--models", str(tmp_path / "m"))
    assert result.exit_code == 2 and "env 'ball_run' has 7 and 2" in result.stderr
    assert _import(str(path), "--env", ENV, "--models", str(tmp_path / "m")).exit_code == 0
    again = _import(str(path), "--env", ENV, "--models", str(tmp_path / "m"))
    assert again.exit_code == 2 and "--force" in again.stderr
    assert _import(str(path), "--env", ENV, "--models", str(tmp_path / "m"), "--force").exit_code == 0


def test_a_squashed_policy_feeds_the_lipschitz_and_certificate_code(trained: dict[str, tuple[Path, Any]],
                                                                    tmp_path: Path) -> None:
    """The imported SAC actor's layers (…, Tanh, diagonal Linear) are an ordinary MLP for the Lipschitz code, and the
    closed-loop certificate with it is sound against the sequence attack."""
    policy = _imported(tmp_path, trained["sac"][0])
    obs = torch.as_tensor(_obs_batch())
    seq = policy.as_sequential(torch.float64)
    assert isinstance(seq[-2], nn.Tanh) and isinstance(seq[-1], nn.Linear)
    spec = extract_network(seq)
    torch.testing.assert_close(to_torch(spec)(obs.double()).float(), policy(obs), atol=1e-5, rtol=0)
    torch.manual_seed(0)
    loop = ClosedLoop.from_models(policy, DynamicsModel(3, 1, (16,)), ConstraintNet(3, (16,)))
    torch.testing.assert_close(loop.action(obs.double()).float(), policy(obs), atol=1e-5, rtol=0)
    cert = certify_loop(loop, obs[:4].double(), 0.05, 3, CertificateConfig(threads=1, attack_iterations=10,
                                                                           attack_restarts=2))
    assert bool((cert.found <= cert.propagation + 1e-9).all())
    assert bool((cert.found > 0).all())


def test_an_unsquashed_policy_describes_itself_as_before() -> None:
    """Cards written before squashing existed hold exactly these keys; they keep loading the same layers."""
    policy = GaussianPolicy(3, 1, (8,), action_low=[-2.0], action_high=[2.0])
    assert set(policy.architecture()) == {"class", "obs_dim", "act_dim", "hidden", "activation", "obs_clip"}
    assert len(policy.mean_net) == 3
    with pytest.raises(ValueError, match="both action bounds must be finite"):
        GaussianPolicy(3, 1, (8,), squash="tanh")


def test_an_sb3_policy_of_a_registry_env_is_the_expert_the_other_commands_use(tmp_path: Path) -> None:
    """A SAC actor trained (briefly) on ball_run, imported with --env ball_run: same actions as SB3, and
    `certify evaluate --models` runs it as the victim."""
    env = envs.make("ball_run")
    model = sb3.SAC("MlpPolicy", env, learning_starts=50, seed=0, device="cpu", policy_kwargs={"net_arch": [32, 32]})
    model.learn(100)
    model.save(tmp_path / "sac_ball.zip")
    env.close()
    models = tmp_path / "models"
    result = _import(str(tmp_path / "sac_ball.zip"), "--env", "saferl/SafetyBallRun-v0", "--models", str(models))
    assert result.exit_code == 0, result.stderr
    assert json.loads(result.stdout)["env"] == "ball_run"  # the registry's short name
    policy = load_role("ball_run", "expert", models)
    obs = np.random.default_rng(0).normal(size=(64, 7)).astype(np.float32)
    np.testing.assert_allclose(policy.act(obs), model.predict(obs, deterministic=True)[0], atol=1e-5, rtol=0)
    evaluated = CliRunner().invoke(cli, ["evaluate", "--env", "ball_run", "--models", str(models), "--episodes", "1",
                                         "--json"])
    assert evaluated.exit_code == 0, evaluated.stderr
    assert json.loads(evaluated.stdout)["episodes"] == 1
