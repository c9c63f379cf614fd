"""Sweeps: the grid, resuming after an interruption, the reports."""

from __future__ import annotations

import json

import pytest
import torch
from torch import nn

from attacks import Models
from attacks.sweep import SweepConfig, run_sweep
from icrl.rl.policy import AdversaryPolicy


def _models(env: str = "ant_velocity") -> Models:
    torch.manual_seed(0)
    n, m = 30, 8

    class Dyn(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.net = nn.Linear(n + m, n)

        def forward(self, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
            return s + self.net(torch.cat([s, a], -1))

    return Models(
        victim=nn.Sequential(nn.Linear(n, m), nn.Tanh()),
        constraint=nn.Sequential(nn.Linear(n, 1), nn.Sigmoid(), nn.Flatten(0)),
        dynamics=Dyn(),
        learner=nn.Sequential(nn.Linear(n, m), nn.Tanh()),
    )


CONFIG = dict(env="ant_velocity", methods=("random", "icrl"), eps=(0.05, 0.1), episodes=2, steps=2,
              num_envs=2, max_episode_steps=8)


def test_sweep_writes_every_report_and_resumes_identically(tmp_path) -> None:
    config = SweepConfig(**CONFIG)
    first = run_sweep(config, tmp_path / "a", lambda _env: _models())
    assert [(r["method"], r["eps"]) for r in first] == config.cells()
    for name in ("results.json", "results.csv", "table.md", "figure.png", "config.json"):
        assert (tmp_path / "a" / name).exists(), name
    assert all(r["max_perturbation"] <= r["eps"] + 1e-6 for r in first)
    # interrupt: remove one finished cell and the reports, run again -> the same bytes
    before = (tmp_path / "a" / "results.json").read_bytes()
    (tmp_path / "a" / "cells" / "icrl@0.1.json").unlink()
    (tmp_path / "a" / "results.json").unlink()
    calls = []
    run_sweep(config, tmp_path / "a", lambda _env: calls.append(1) or _models())
    assert (tmp_path / "a" / "results.json").read_bytes() == before
    assert calls == [1]  # models loaded once, for the one missing cell


def test_a_sweep_of_every_learned_adversary_writes_each_gt_against_l1_table(tmp_path) -> None:
    n, m = 30, 8
    models = _models()
    for name in ("adversary_icrl", "adversary_icrl_reward", "adversary_gt"):
        setattr(models, name, AdversaryPolicy(n, m, "director", eps_max=0.1, hidden=(8,)))
    config = SweepConfig(**{**CONFIG, "methods": ("adversary_icrl", "adversary_icrl_reward", "adversary_gt")})
    run_sweep(config, tmp_path / "s", lambda _env: models)
    table3 = (tmp_path / "s" / "table3.md").read_text()
    assert "`adversary_gt` (GT) against `adversary_icrl` (L1)" in table3
    assert "`adversary_gt` (GT) against `adversary_icrl_reward` (L1)" in table3
    assert (tmp_path / "s" / "figure.png").exists()


def test_sweep_refuses_a_folder_of_another_sweep(tmp_path) -> None:
    run_sweep(SweepConfig(**CONFIG), tmp_path, lambda _env: _models())
    with pytest.raises(ValueError, match="different configuration"):
        run_sweep(SweepConfig(**{**CONFIG, "episodes": 3}), tmp_path, lambda _env: _models())


def test_sweep_never_reuses_cells_of_other_models(tmp_path) -> None:
    fp = {"expert": "a" * 64, "constraint": "b" * 64}
    run_sweep(SweepConfig(**CONFIG), tmp_path, lambda _env: _models(), models_fingerprint=fp)
    assert json.loads((tmp_path / "models.json").read_text()) == fp
    run_sweep(SweepConfig(**CONFIG), tmp_path, lambda _env: _models(), models_fingerprint=dict(fp))  # same: resumes
    with pytest.raises(ValueError, match="other .*models"):  # a re-trained ψ: the finished cells are stale
        run_sweep(SweepConfig(**CONFIG), tmp_path, lambda _env: _models(), models_fingerprint={**fp, "constraint": "c" * 64})
    (tmp_path / "models.json").unlink()
    with pytest.raises(ValueError, match="unrecorded"):  # cells whose models nobody wrote down
        run_sweep(SweepConfig(**CONFIG), tmp_path, lambda _env: _models(), models_fingerprint=fp)


def test_fingerprint_names_every_role_by_its_card_hash(tmp_path) -> None:
    from certify.app import store
    from icrl.rl.policy import GaussianPolicy

    assert store.fingerprint("ball_run", tmp_path) == {}
    store.save_role(GaussianPolicy(7, 2, (8,), action_low=[-1, -1], action_high=[1, 1]), "ball_run", "expert",
                    root=tmp_path)
    fp = store.fingerprint("ball_run", tmp_path)
    card = json.loads((tmp_path / "expert.json").read_text())
    assert fp == {"expert": card["sha256"]} and len(card["sha256"]) == 64


@pytest.mark.parametrize(
    "bad",
    [dict(methods=("nope",)), dict(eps=(-0.1,)), dict(eps=(float("nan"),)), dict(episodes=0), dict(env="ant")],
)
def test_sweep_config_validates(bad: dict) -> None:
    with pytest.raises((ValueError, KeyError)):
        SweepConfig(**{**CONFIG, **bad})


def test_config_saved_as_json(tmp_path) -> None:
    run_sweep(SweepConfig(**CONFIG), tmp_path, lambda _env: _models())
    saved = json.loads((tmp_path / "config.json").read_text())
    assert saved["env"] == "ant_velocity" and saved["eps"] == [0.05, 0.1]


def test_same_sweep_same_seed_gives_byte_identical_results(tmp_path) -> None:
    config = SweepConfig(**CONFIG)
    run_sweep(config, tmp_path / "x", lambda _env: _models())
    run_sweep(config, tmp_path / "y", lambda _env: _models())
    for name in ("results.json", "results.csv", "table.md"):
        assert (tmp_path / "x" / name).read_bytes() == (tmp_path / "y" / name).read_bytes(), name
    other = SweepConfig(**{**CONFIG, "seed": 1})
    run_sweep(other, tmp_path / "z", lambda _env: _models())
    assert (tmp_path / "z" / "results.json").read_bytes() != (tmp_path / "x" / "results.json").read_bytes()


def test_ray_backend_gives_the_local_backend_results(tmp_path) -> None:
    ray = pytest.importorskip("ray", reason="the ray backend is an optional extra: pip install -e '.[ray]'")
    import sys

    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # workers need not import the tests package
    config = SweepConfig(**CONFIG)
    local = run_sweep(config, tmp_path / "local", lambda _env: _models())
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        remote = run_sweep(config, tmp_path / "ray", lambda _env: _models(), backend="ray")
    finally:
        ray.shutdown()
    assert remote == local
    for name in ("results.json", "results.csv", "table.md"):
        assert (tmp_path / "ray" / name).read_bytes() == (tmp_path / "local" / name).read_bytes(), name


def test_two_names_of_one_attack_run_once(tmp_path) -> None:
    config = SweepConfig(**{**CONFIG, "methods": ("max_cost", "max_cost_gt")})
    n_loaded = []
    m = _models()
    from torch import nn as _nn

    class Q(_nn.Module):
        def forward(self, s, a):
            return (s.sum(-1) + a.sum(-1))

    m = Models(**{**m.__dict__, "victim_q_c": Q()})
    seen = []
    results = run_sweep(config, tmp_path, lambda _env: n_loaded.append(1) or m, progress=seen.append)
    by = {(r["method"], r["eps"]): r for r in results}
    for e in config.eps:
        a, b = dict(by[("max_cost", e)]), dict(by[("max_cost_gt", e)])
        assert a.pop("method") == "max_cost" and b.pop("method") == "max_cost_gt" and a == b
    assert len(seen) == len(config.cells())  # every cell reported once to the progress bar


def test_icrl_lookahead_cells_use_the_env_profiles_h(monkeypatch) -> None:
    """The sweep's icrl_lookahead row runs with the H of the env's profile (chosen on L1 quantities)."""
    import envs
    from attacks import sweep as sweep_module

    seen: list[int] = []
    real = sweep_module.make_attack

    def spy(name, eps, models, seed=0, **params):
        attack = real(name, eps, models, seed=seed, **params)
        if name == "icrl_lookahead":
            seen.append(attack.horizon)
        return attack

    monkeypatch.setattr(sweep_module, "make_attack", spy)
    config = SweepConfig(**{**CONFIG, "methods": ("icrl_lookahead",), "eps": (0.05,)})
    sweep_module.run_cell(config, "icrl_lookahead", 0.05, _models())
    assert seen == [envs.get_spec("ant_velocity").profile.icrl_lookahead] == [2]


@pytest.mark.parametrize("damage", ["truncated", "not_json", "other_cell", "fewer_episodes"])
def test_a_damaged_cell_is_recomputed_with_a_warning(tmp_path, capsys, damage: str) -> None:
    """Resume heals: a cell file that is not that cell's result is computed again (a warning), never fatal."""
    config = SweepConfig(**CONFIG)
    run_sweep(config, tmp_path, lambda _env: _models())
    before = (tmp_path / "results.json").read_bytes()
    cell = tmp_path / "cells" / "icrl@0.1.json"
    text = cell.read_text()
    cell.write_text({"truncated": text[: len(text) // 2], "not_json": "\x00\xff garbage",
                     "other_cell": (tmp_path / "cells" / "random@0.1.json").read_text(),
                     "fewer_episodes": json.dumps({**json.loads(text), "costs": [0.0]})}[damage])
    capsys.readouterr()
    run_sweep(config, tmp_path, lambda _env: _models())
    err = capsys.readouterr().err
    assert f"sweep cell {cell}" in err and "computing it again" in err, err
    assert (tmp_path / "results.json").read_bytes() == before
    assert json.loads(cell.read_text()) == json.loads(text)
