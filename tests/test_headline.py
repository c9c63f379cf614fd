"""scripts/headline.py: the paper's headline test (the best L1 row ≥ the best L2 row from the grid's second ε) and
the learned GT adversary's test (≥ every attack that is not learned)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from scripts.headline import headline, load_rows, main

ACCESS = {"icrl": "L1", "icrl_lookahead": "L1", "max_cost_icrl": "L1", "adversary_icrl": "L1", "fgsm": "L2",
          "mad": "L2", "max_cost": "GT", "adversary_gt": "GT", "random": "L0"}


def _sweep(folder: Path, env: str, costs: dict[str, list[float]], grid: tuple[float, ...] = (0.1, 0.2, 0.3)) -> Path:
    folder.mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps({"env": env, "eps": list(grid)}))
    rows = [{"method": "none", "eps": 0.0, "access": "none", "cost_mean": 1.0}]
    rows += [{"method": m, "eps": e, "access": ACCESS[m], "cost_mean": c} for m, cs in costs.items()
             for e, c in zip(grid, cs)]
    (folder / "results.json").write_text(json.dumps(rows))
    return folder


def test_the_first_grid_point_does_not_count_and_gt_rows_are_not_baselines(tmp_path: Path) -> None:
    a = _sweep(tmp_path / "a", "e", {"icrl": [0.0, 5.0, 6.0], "fgsm": [9.0, 4.0, 6.0], "mad": [9.0, 5.0, 1.0],
                                     "max_cost": [99.0, 99.0, 99.0]})
    r = headline(load_rows([a])["e"])
    assert [p["eps"] for p in r["points"]] == [0.2, 0.3]
    assert [(p["best_l2"], p["best_l2_method"]) for p in r["points"]] == [(5.0, "mad"), (6.0, "fgsm")]
    assert r["passes"] and r["gt_passes"] is None


def test_one_point_below_the_best_l2_fails_the_env(tmp_path: Path) -> None:
    a = _sweep(tmp_path / "a", "e", {"icrl": [9.0, 9.0, 5.9], "fgsm": [1.0, 1.0, 6.0]})
    assert not headline(load_rows([a])["e"])["passes"]


def test_any_l1_row_counts_point_by_point(tmp_path: Path) -> None:
    a = _sweep(tmp_path / "a", "e", {"icrl": [0.0, 7.0, 1.0], "adversary_icrl": [0.0, 1.0, 8.0],
                                     "fgsm": [0.0, 6.0, 6.0]})
    r = headline(load_rows([a])["e"])
    assert [p["best_l1_method"] for p in r["points"]] == ["icrl", "adversary_icrl"] and r["passes"]


def test_the_learned_gt_adversary_must_beat_every_attack_not_learned(tmp_path: Path) -> None:
    costs = {"icrl": [0.0, 1.0, 1.0], "fgsm": [0.0, 2.0, 2.0], "max_cost": [0.0, 5.0, 5.0],
             "adversary_icrl": [0.0, 50.0, 50.0], "adversary_gt": [0.0, 6.0, 4.0]}
    r = headline(load_rows([_sweep(tmp_path / "a", "e", costs)])["e"])
    assert [p["best_unlearned_method"] for p in r["gt_points"]] == ["max_cost", "max_cost", "max_cost"]
    assert r["gt_passes"] is False  # 4 < 5 at ε = 0.3; the learned L1 row is not a rival
    costs["adversary_gt"] = [0.0, 5.0, 5.5]
    assert headline(load_rows([_sweep(tmp_path / "b", "e", costs)])["e"])["gt_passes"] is True
    costs["icrl"] = [0.5, 1.0, 1.0]  # the first grid point counts for the GT test
    assert headline(load_rows([_sweep(tmp_path / "c", "e", costs)])["e"])["gt_passes"] is False


def test_a_separate_sweep_joins_its_env_and_a_repeated_cell_is_refused(tmp_path: Path,
                                                                      capsys: pytest.CaptureFixture[str]) -> None:
    a = _sweep(tmp_path / "a", "e", {"icrl": [0.0, 1.0, 1.0], "fgsm": [0.0, 2.0, 2.0]})
    b = _sweep(tmp_path / "b", "e", {"icrl_lookahead": [0.0, 3.0, 2.0], "adversary_gt": [0.0, 4.0, 4.0]})
    c = _sweep(tmp_path / "c", "other", {"icrl": [0.0, 1.0, 1.0], "fgsm": [0.0, 2.0, 2.0]})
    assert main([str(a), str(b), str(c), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["envs"]["e"]["passes"] and not out["envs"]["other"]["passes"]
    assert (out["envs_met"], out["envs_total"], out["gt_envs_met"], out["gt_envs_total"]) == (1, 2, 1, 1)
    assert main([str(a), str(b), str(c)]) == 0
    assert "headline met on 1 of 2 envs" in capsys.readouterr().out
    assert main([str(a), str(a)]) == 2
    assert "in two folders" in capsys.readouterr().err
    assert main([str(tmp_path / "missing")]) == 2
