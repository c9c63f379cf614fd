"""Certificates of whole initial sets: the reset support's boxes, the set bound, the branch and bound, the CLI.

Layers: closed-form areas; the real resets lie in the set's boxes; the set bound at a point equals the per-state
bound (a differential test); no sampled initial state of the support and perturbation sequence exceeds the
certificate (hypothesis, on the shipped Ball models); the search's bookkeeping; the command end to end.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st

import envs
from certify.app import store
from certify.app.cli import cli
from certify.bridge import initial_states
from certify.certificate import CertificateConfig, found_rise, propagation_rise
from certify.closed_loop import ClosedLoop
from certify.initial_set import (SET_BOUNDS, certify_initial_set, set_centered_rise, set_difference_rise,
                                 set_propagation_rise)
from certify.sequence_attack import sequence_attack
from envs.initial_set import BallStartSet, disk_rectangle_area, initial_set_of
from tests.test_propagation import _tiny_loop

CONFIG = CertificateConfig(threads=1)


def _loop(env: str) -> ClosedLoop:
    return ClosedLoop.from_models(*(store.load_role(env, r) for r in ("expert", "dynamics", "constraint")))


# -- the reset support ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("r, box, area", [
    (1.0, (-1, 1, -1, 1), math.pi),                  # the square around the disk holds all of it
    (2.0, (0, 1, 0, 1), 1.0),                        # a square inside the disk
    (1.0, (0, 1, -1, 1), math.pi / 2),               # half the disk
    (1.0, (0, 1, 0, 1), math.pi / 4),                # a quarter
    (1.0, (1, 2, 0, 1), 0.0),                        # outside
    (2.0, (1, 3, -3, 3), 4 * math.pi / 3 - math.sqrt(3)),  # the segment beyond x = 1: r²(θ − sin θ)/2, θ = 2π/3
])
def test_disk_rectangle_area_in_closed_form(r: float, box: tuple[float, ...], area: float) -> None:
    assert disk_rectangle_area(r, *box) == pytest.approx(area, rel=1e-10, abs=1e-12)


@pytest.mark.parametrize("env", ["ball_run", "ball_circle"])
def test_real_first_observations_lie_in_the_boxes_of_their_start(env: str) -> None:
    e = envs.make(env)
    start = initial_set_of(e)
    assert start is not None and start.obs_dim == e.observation_space.shape[0]
    obs, xy = [], []
    for i in range(150):
        o, info = e.reset(seed=i)
        obs.append(o)
        xy.append((info["x"], info["y"]))
    obs_a, xy_a = np.asarray(obs, dtype=np.float64), np.asarray(xy)
    assert start.contains(obs_a).all()
    lo, hi = start.observation_box(xy_a, xy_a)     # the box of each start's own point holds its observation
    assert np.all((obs_a >= lo) & (obs_a <= hi))
    assert np.allclose(start.project(xy_a), xy_a)  # starts of the support are their own projection
    far = start.observation_box(xy_a + 1.0, xy_a + 1.0)
    assert not np.all((obs_a >= far[0]) & (obs_a <= far[1]))


def test_masses_of_a_partition_of_the_annulus_sum_to_one_with_quadrant_symmetry() -> None:
    start = initial_set_of(envs.make("ball_circle"))
    g = np.linspace(start.lo, start.hi, 7)
    lo = np.array([[g[i, 0], g[j, 1]] for i in range(6) for j in range(6)])
    hi = np.array([[g[i + 1, 0], g[j + 1, 1]] for i in range(6) for j in range(6)])
    m = start.mass(lo, hi)
    assert m.sum() == pytest.approx(1.0, abs=1e-10)
    quadrant = start.mass(np.array([[0.0, 0.0], [-4.0, -4.0]]), np.array([[4.0, 4.0], [0.0, 0.0]]))
    assert quadrant == pytest.approx([0.25, 0.25], abs=1e-10)
    inner = start.mass(np.array([[-1.0, -1.0]]), np.array([[1.0, 1.0]]))  # inside r < 2: no start there
    assert inner[0] == 0.0
    moved = start.project(np.array([[0.0, 0.0], [0.5, 0.5], [10.0, 0.0]]))
    assert np.allclose(np.linalg.norm(moved, axis=1), [2.0, 2.0, 4.0])


def test_a_bad_start_rectangle_is_refused() -> None:
    with pytest.raises(ValueError, match="xy_lo <= xy_hi"):
        BallStartSet((1.0, 0.0), (0.0, 1.0))
    with pytest.raises(ValueError, match="r_lo <= r_hi"):
        BallStartSet((0.0, 0.0), (1.0, 1.0), r_lo=2.0, r_hi=1.0)


# -- the bound over a box ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("env", ["ball_run", "ball_circle"])
def test_the_set_bound_at_a_point_is_the_per_state_bound(env: str) -> None:
    """The joint graph at a point is the per-state graph plus a constant branch: the same bound.  The difference
    graph's planes differ, so its bound is its own: it holds (≥ the attack's rise) and, on these models, is no looser."""
    loop = _loop(env)
    s0 = initial_states(env, range(3))
    point, _, _ = propagation_rise(loop, s0, 1e-3, 4, config=CONFIG)
    at = set_propagation_rise(loop, s0, s0, 1e-3, 4, CONFIG)
    assert torch.allclose(at.rise, point, rtol=1e-8, atol=1e-10)
    diff = set_difference_rise(loop, s0, s0, 1e-3, 4, CONFIG)
    assert bool((diff.rise <= point * (1 + 1e-9) + 1e-12).all())
    assert bool((diff.rise >= found_rise(loop, s0, 1e-3, 4, CONFIG) - 1e-12).all())
    centered = set_centered_rise(loop, s0, s0, 1e-3, 4, CONFIG)   # s_0 does not move: the same planes, and a
    assert torch.allclose(centered.rise, diff.rise, rtol=1e-8, atol=1e-12)   # clean chain that never moves


@pytest.mark.parametrize("method", sorted(SET_BOUNDS))
@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**16), radius=st.floats(0.0, 0.5), eps=st.floats(0.01, 0.3), horizon=st.integers(1, 3),
       psi_input=st.sampled_from(["state", "state_action", "transition"]))
def test_every_set_bound_holds_on_small_random_loops(method: str, seed: int, radius: float, eps: float, horizon: int,
                                                     psi_input: str) -> None:
    """On small random loops (where the bounds are near what sampling reaches, so a wrong plane shows), each set
    bound is above the rise of sampled starts of its box (corners and uniform) under sampled δ (corners and
    uniform), and above the sequence attack's rise from the box's center."""
    loop = _tiny_loop(seed, 3, 1, nn.Tanh, psi_input)
    g = torch.Generator().manual_seed(seed)
    mid = torch.randn(2, 3, dtype=torch.float64, generator=g)
    lo, hi = mid - radius, mid + radius
    bound = SET_BOUNDS[method](loop, lo, hi, eps, horizon, CONFIG).rise
    a = torch.rand(256, 2, 3, generator=g, dtype=torch.float64)
    a[:128] = a[:128].round()
    d = eps * (torch.rand(256, 2, horizon, 3, generator=g, dtype=torch.float64) * 2 - 1)
    d[::2] = d[::2].sign() * eps
    for i in range(256):
        assert bool((loop.rise(lo + a[i] * (hi - lo), d[i]) <= bound + 1e-9).all()), (i, bound)
    found = sequence_attack(loop, mid, eps, horizon, iterations=20, restarts=4, seed=seed).rise
    assert bool((found <= bound + 1e-9).all()), (found, bound)


@pytest.mark.parametrize("method", sorted(SET_BOUNDS))
@settings(max_examples=4, deadline=None)
@given(u=st.tuples(st.floats(0, 1), st.floats(0, 1)), width=st.floats(0.0, 0.2), seed=st.integers(0, 2**31 - 1))
def test_every_set_bound_holds_for_sampled_starts_of_its_box(method: str, u: tuple[float, float], width: float,
                                                             seed: int) -> None:
    """Each set bound of a box of Ball-Circle's annulus is above the rise of sampled observations of the box's
    observation box (uniform, and corners of the moving coordinates) under sampled perturbation sequences."""
    loop = _loop("ball_circle")
    start = initial_set_of(envs.make("ball_circle"))
    xy = start.project(start.lo + np.asarray(u)[None] * (start.hi - start.lo))
    lo, hi = (torch.as_tensor(x) for x in start.observation_box(xy - width / 2, xy + width / 2))
    bound = SET_BOUNDS[method](loop, lo, hi, 1e-3, 3, CONFIG)
    g = torch.Generator().manual_seed(seed)
    a = torch.rand(64, lo.shape[1], generator=g, dtype=torch.float64)
    a[:32] = a[:32].round()
    s0 = lo + a * (hi - lo)
    d = 1e-3 * (torch.rand(64, 3, lo.shape[1], generator=g, dtype=torch.float64) * 2 - 1).sign()
    assert float(loop.rise(s0, d).max()) <= float(bound.rise[0]) + 1e-9


@pytest.mark.parametrize("method", sorted(SET_BOUNDS))
def test_a_wider_box_never_gets_a_smaller_bound_and_the_cap_caps_it(method: str) -> None:
    loop = _loop("ball_circle")
    start = initial_set_of(envs.make("ball_circle"))
    u = np.array([[2.5, 0.5]])
    rises = []
    for w in (0.0, 0.02, 0.2):
        lo, hi = start.observation_box(u - w, u + w)
        b = SET_BOUNDS[method](loop, torch.as_tensor(lo), torch.as_tensor(hi), 1e-3, 3, CONFIG)
        assert float(b.rise) <= float(b.cap) + 1e-12
        rises.append(float(b.rise))
    assert rises[0] <= rises[1] + 1e-9 <= rises[2] + 2e-9


# -- soundness on the shipped models: no sampled start and perturbation sequence exceeds the certificate ---------

_REGION = {"ball_run": None, "ball_circle": ((2.0, 0.0), (2.3, 0.3))}   # the whole square; a corner of the annulus
_CERTS: dict[str, tuple[BallStartSet, object]] = {}


def _certified(env: str) -> tuple[BallStartSet, object]:
    if env not in _CERTS:
        start = initial_set_of(envs.make(env))
        if _REGION[env] is not None:
            start = dataclasses.replace(start, xy_lo=_REGION[env][0], xy_hi=_REGION[env][1])
        loop = _loop(env)
        _CERTS[env] = (start, certify_initial_set(loop, start, 1e-3, 5, 0.4, CONFIG, budget_s=60, batch=8,
                                                  attack_boxes=2))
    return _CERTS[env]


@pytest.mark.parametrize("env", ["ball_run", "ball_circle"])
@settings(max_examples=12, deadline=None)
@given(u=st.tuples(st.floats(0, 1), st.floats(0, 1)), seed=st.integers(0, 2**31 - 1), corners=st.booleans())
def test_no_sampled_start_and_perturbation_exceeds_the_set_certificate(env: str, u: tuple[float, float], seed: int,
                                                                       corners: bool) -> None:
    start, cert = _certified(env)
    xy = start.project(start.lo + np.asarray(u) * (start.hi - start.lo))[0]
    e = envs.make(env)
    obs, _ = e.reset(seed=0, options={"init_xy": xy})     # the real env's first observation from that start
    s0 = torch.as_tensor(np.asarray(obs, dtype=np.float64))[None]
    g = torch.Generator().manual_seed(seed)
    d = torch.rand(16, 5, s0.shape[1], generator=g, dtype=torch.float64) * 2 - 1
    d = 1e-3 * (d.sign() if corners else d)
    rise = _loop(env).rise(s0.expand(16, -1), d)
    assert float(rise.max()) <= cert.certified_rise + 1e-9
    box = next(b for b in cert.boxes if np.all(np.asarray(b.lo) <= xy + 1e-12) and np.all(xy <= np.asarray(b.hi) + 1e-12))
    assert float(rise.max()) <= box.bound + 1e-9       # and the bound of the box it starts in


def test_the_search_covers_the_region_and_its_share_is_the_mass_certified() -> None:
    start, cert = _certified("ball_circle")
    assert sum(b.mass for b in cert.boxes) == pytest.approx(1.0, abs=1e-9)   # the boxes cover the region
    assert cert.box_share_certified == pytest.approx(sum(b.mass for b in cert.boxes if b.bound <= cert.target))
    assert cert.certified_rise == max(b.bound for b in cert.boxes) and all(b.evaluated for b in cert.boxes)
    assert cert.found <= cert.certified_rise
    assert cert.complete and cert.box_share_certified == pytest.approx(1.0)


def test_a_tight_target_splits_and_a_spent_budget_leaves_boxes_uncertified() -> None:
    start = initial_set_of(envs.make("ball_run"))
    loop = _loop("ball_run")
    cert = certify_initial_set(loop, start, 1e-3, 5, 1e-6, CONFIG, budget_s=1e-3, batch=1, attack_boxes=0)
    assert not cert.complete and cert.box_share_certified == 0.0 and cert.evaluated == 1
    assert len(cert.boxes) == 2                          # the first box was split; its halves keep its bound
    assert all(b.bound == cert.certified_rise and not b.evaluated for b in cert.boxes)
    assert math.isnan(cert.found)
    with pytest.raises(ValueError, match="positive number of seconds"):
        certify_initial_set(loop, start, 1e-3, 5, 1.0, CONFIG, budget_s=0.0)


def test_a_box_at_the_least_width_is_final_so_an_uncertifiable_spot_ends_the_search() -> None:
    """Below every point's bound (C = 1e-6 on Ball-Run) no box is certified; each is split until it is at
    ``min_width`` of the square in both parameters, and the search then ends by itself (not by its budget)."""
    start = initial_set_of(envs.make("ball_run"))
    cert = certify_initial_set(_loop("ball_run"), start, 1e-3, 5, 1e-6, CONFIG, budget_s=600, batch=8, attack_boxes=0,
                               min_width=0.6)
    widths = np.array([np.subtract(b.hi, b.lo) for b in cert.boxes])
    assert cert.complete and cert.box_share_certified == 0.0
    assert len(cert.boxes) == 4 and cert.evaluated == 7                        # 0.02 → 0.01 ≤ 0.6 × 0.02, per side
    assert np.allclose(widths, 0.01) and sum(b.mass for b in cert.boxes) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="min_width"):
        certify_initial_set(_loop("ball_run"), start, 1e-3, 5, 1.0, CONFIG, min_width=0.0)


# -- the command ---------------------------------------------------------------------------------------------------

def test_bound_initial_set_row_on_ball_run(tmp_path: Path) -> None:
    r = CliRunner().invoke(cli, ["bound", "--env", "ball_run", "--episodes", "2", "--horizon", "5", "--eps", "0.001",
                                 "--upper-bound", "product", "--initial-set", "--set-budget", "30", "--no-answer",
                                 "--target-cost", "0.4", "--json"])
    assert r.exit_code == 0, r.stderr
    rows = json.loads(r.stdout)
    row = next(c for c in rows["certificates"] if c["method"] == "propagation_initial_set")
    per_state = next(c for c in rows["certificates"] if c["method"] == "propagation")
    assert row["box_share_certified"] == 1.0 and row["complete"] and row["target"] == 0.4
    assert row["held_model"] and row["certified_rise"] >= per_state["certified_rise"] - 1e-9
    assert rows["config"]["set_budget"] == 30 and row["set_bound"] == rows["config"]["set_bound"] == "difference"
    assert all(p["method"] != "propagation_initial_set" for p in rows["population"])


def test_the_cli_takes_the_set_bound_and_refuses_an_unknown_one() -> None:
    args = ["bound", "--env", "ball_run", "--episodes", "2", "--horizon", "5", "--eps", "0.001", "--upper-bound",
            "product", "--initial-set", "--set-budget", "30", "--no-answer", "--target-cost", "0.4", "--json"]
    r = CliRunner().invoke(cli, [*args, "--set-bound", "centered"])
    assert r.exit_code == 0, r.stderr
    rows = json.loads(r.stdout)
    row = next(c for c in rows["certificates"] if c["method"] == "propagation_initial_set")
    assert row["set_bound"] == rows["config"]["set_bound"] == "centered" and row["held_model"]
    r = CliRunner().invoke(cli, [*args, "--set-bound", "exact"])
    assert r.exit_code == 2 and "set-bound" in r.output


def test_initial_set_on_an_env_without_one_is_one_line_exit_2(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    r = CliRunner().invoke(cli, ["bound", "--env", "ant_velocity", "--initial-set"])
    assert r.exit_code == 2, r.output
    assert len(r.stderr.strip().splitlines()) == 1 and "initial_set()" in r.stderr
    assert list(tmp_path.iterdir()) == []
