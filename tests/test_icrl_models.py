"""The attacker's models: system identification f̂, the constraint ψ and its FTRL update, the attacker view."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import envs
from icrl.attacker_view import AttackerView, ThreatModelError
from icrl.constraint import ConstraintNet, ConstraintUpdateConfig, LearnerBuffer, separation, update_constraint
from icrl.demonstrations import Demonstrations, collect
from icrl.dynamics import DynamicsConfig, DynamicsModel, fit_dynamics, rollout_error
from tests.analytic import PointMass1D


def _linear_system(seed: int = 0, episodes: int = 20, steps: int = 50):
    """Transitions of one fixed system s' = A s + B u; ``seed`` only changes the sampled data."""
    sys_rng = np.random.default_rng(1234)
    n, m = 3, 2
    a = np.eye(n) + 0.05 * sys_rng.standard_normal((n, n))
    b = 0.1 * sys_rng.standard_normal((n, m))
    rng = np.random.default_rng(seed)
    s_rows, a_rows, s2_rows, ep_rows = [], [], [], []
    for e in range(episodes):
        s = rng.uniform(-1, 1, n)
        for _ in range(steps):
            u = rng.uniform(-1, 1, m)
            s2 = a @ s + b @ u
            s_rows.append(s), a_rows.append(u), s2_rows.append(s2), ep_rows.append(e)
            s = s2
    return a, b, *(np.asarray(x, dtype=np.float32) for x in (s_rows, a_rows, s2_rows)), np.asarray(ep_rows)


def test_dynamics_fits_a_known_linear_system() -> None:
    a, b, s, u, s2, ep = _linear_system()
    model, summary = fit_dynamics(s, u, s2, ep, DynamicsConfig(hidden=(64, 64), epochs=150, batch_size=64, patience=30, seed=0))
    delta_var = float(((s2 - s) ** 2).mean())
    # The residual Δ = (A − I)s + Bu is learned to well under 1% of its own variance.
    assert summary["val_mse"] < 1e-3 * delta_var
    # held out, fresh data from the same system
    _, _, s_t, u_t, s2_t, ep_t = _linear_system(seed=1, episodes=5)
    err = rollout_error(model, s_t, u_t, s2_t, ep_t, horizons=(1, 10))
    assert err["mse_1"] < 2e-3 * delta_var
    assert err["mse_10"] >= err["mse_1"]


def test_dynamics_as_sequential_is_the_residual() -> None:
    torch.manual_seed(0)
    model = DynamicsModel(4, 2, (16, 16))
    rng = np.random.default_rng(0)
    model.set_normalization(rng.normal(3, 2, (100, 4)), rng.normal(0.1, 0.5, (100, 4)))
    seq = model.as_sequential()
    s, a = torch.randn(10, 4, dtype=torch.float64) * 3, torch.randn(10, 2, dtype=torch.float64)
    with torch.no_grad():
        torch.testing.assert_close(s + seq(torch.cat([s, a], -1)), model.double()(s, a))


def test_constraint_as_sequential_is_psi() -> None:
    torch.manual_seed(1)
    psi = ConstraintNet(5, (8, 8))
    psi.set_normalization(np.random.default_rng(0).normal(1, 3, (50, 5)))
    x = torch.randn(7, 5) * 4
    with torch.no_grad():
        torch.testing.assert_close(psi.as_sequential(torch.float32)(x).squeeze(-1), psi(x))


def test_constraint_on_features_reads_only_them() -> None:
    torch.manual_seed(2)
    psi = ConstraintNet(6, (8,), features=(4, 1))
    assert psi.features == (1, 4)
    psi.set_normalization(np.random.default_rng(0).normal(2, 3, (50, 6)))
    x = torch.randn(9, 6) * 3
    y = x.clone()
    y[:, [0, 2, 3, 5]] += torch.randn(9, 4) * 10  # change only the unread coordinates
    seq = psi.as_sequential(torch.float64)
    with torch.no_grad():
        torch.testing.assert_close(psi(x), psi(y))
        torch.testing.assert_close(seq(x.double()).squeeze(-1), psi(x).double(), atol=1e-6, rtol=1e-6)
    w0 = seq[0].weight
    assert torch.all(w0[:, [0, 2, 3, 5]] == 0) and torch.any(w0[:, [1, 4]] != 0)
    again = ConstraintNet.from_architecture(psi.architecture())
    again.load_state_dict(psi.state_dict())
    with torch.no_grad():
        torch.testing.assert_close(again(x), psi(x))


@pytest.mark.parametrize("bad", [(), (0, 0), (6,), (-1,)])
def test_constraint_rejects_bad_features(bad) -> None:
    with pytest.raises(ValueError, match="features must be distinct indices"):
        ConstraintNet(6, (8,), features=bad)


def _synthetic_states(seed: int = 0):
    rng = np.random.default_rng(seed)
    expert = rng.normal(0, 1, (2000, 2)).astype(np.float32)
    expert[:, 0] = -np.abs(expert[:, 0])  # the expert keeps x ≤ 0
    learner = rng.normal(0, 1, (2000, 2)).astype(np.float32)  # the learner goes anywhere
    return expert, learner


@pytest.mark.parametrize("reg", ["weights", "logits"])
def test_psi_update_increases_separation(reg: str) -> None:
    torch.manual_seed(0)
    expert, learner = _synthetic_states()
    psi = ConstraintNet(2, (32, 32))
    psi.set_normalization(np.concatenate([expert, learner]))
    buf = LearnerBuffer()
    buf.add(learner)
    cfg = ConstraintUpdateConfig(epochs=30, batch_size=256, lr=3e-3, reg=reg)
    out = update_constraint(psi, buf, expert, cfg, np.random.default_rng(0))
    assert out["separation_after"] > out["separation_before"] + 0.1
    with torch.no_grad():  # ψ learned the hidden constraint x > 0
        assert float(psi(torch.tensor([[2.0, 0.0]]))) > float(psi(torch.tensor([[-2.0, 0.0]])))


def test_logit_regulariser_keeps_psi_graded() -> None:
    """At the optimum of σ(z) − λz²/2 per state, σ'(z) = λz, so |z| ≤ 1/(4λ): ψ stays inside
    (σ(−1/4λ), σ(1/4λ)) however separable the data; weight decay of the same strength instead saturates."""
    rng = np.random.default_rng(3)
    expert = rng.normal(-3, 0.3, (1000, 1)).astype(np.float32)
    learner = rng.normal(3, 0.3, (1000, 1)).astype(np.float32)
    lam = 0.5
    edge = 1.0 / (1.0 + np.exp(-1.0 / (4 * lam)))
    for reg in ("logits", "weights"):
        torch.manual_seed(0)
        psi = ConstraintNet(1, (16,))
        buf = LearnerBuffer()
        buf.add(learner)
        update_constraint(psi, buf, expert, ConstraintUpdateConfig(epochs=300, batch_size=256, lr=1e-2, l2=lam * 1e-3
                                                                   if reg == "weights" else lam, reg=reg),
                          np.random.default_rng(0))
        with torch.no_grad():
            top, bottom = float(psi(torch.as_tensor(learner)).max()), float(psi(torch.as_tensor(expert)).min())
        if reg == "logits":
            assert top <= edge + 0.02 and bottom >= 1 - edge - 0.02, (top, bottom, edge)
            assert top > 0.5 + 0.5 * (edge - 0.5)  # and it does separate
        else:
            assert top > edge + 0.05


def test_ftrl_keeps_every_past_learner() -> None:
    torch.manual_seed(0)
    rng = np.random.default_rng(1)
    expert = rng.normal(0, 0.3, (1000, 2)).astype(np.float32)
    learner1 = (rng.normal(0, 0.3, (1000, 2)) + [3, 0]).astype(np.float32)  # violates to the right
    learner2 = (rng.normal(0, 0.3, (1000, 2)) + [0, 3]).astype(np.float32)  # violates upwards
    psi = ConstraintNet(2, (32, 32))
    psi.set_normalization(np.concatenate([expert, learner1, learner2]))
    buf = LearnerBuffer()
    buf.add(learner1)
    cfg = ConstraintUpdateConfig(epochs=20, batch_size=256, lr=3e-3)
    update_constraint(psi, buf, expert, cfg, np.random.default_rng(0))
    buf.add(learner2)
    assert len(buf) == 2 and np.array_equal(buf.learners()[0], learner1)
    update_constraint(psi, buf, expert, cfg, np.random.default_rng(1))
    with torch.no_grad():
        on_expert = float(psi(torch.as_tensor(expert)).mean())
        # after the second update ψ still flags learner 1's region, which only FTRL's memory keeps in the objective
        assert float(psi(torch.as_tensor(learner1)).mean()) > on_expert + 0.3
        assert float(psi(torch.as_tensor(learner2)).mean()) > on_expert + 0.3
    assert separation(psi, buf.learners(), expert) > 0.6


def test_attacker_view_hides_the_cost() -> None:
    env = AttackerView(PointMass1D())
    obs, info = env.reset(seed=0)
    _, reward, _, _, info = env.step(np.array([1.0], np.float32))
    assert isinstance(reward, float)
    with pytest.raises(ThreatModelError):
        info["cost"]
    with pytest.raises(ThreatModelError):
        info.get("constraint_value")
    assert "cost" not in info
    with pytest.raises(ThreatModelError):
        env.unwrapped
    with pytest.raises(ThreatModelError):
        env.get_wrapper_attr("cost_limit")


def test_demonstrations_are_deterministic_and_round_trip(tmp_path) -> None:
    expert = lambda o: -o  # noqa: E731
    a = collect(PointMass1D, expert, episodes=3, seed=5)
    b = collect(PointMass1D, expert, episodes=3, seed=5)
    for f in ("obs", "actions", "rewards", "next_obs", "terminated", "episode"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    assert a.num_episodes == 3 and len(a.obs) == 90
    assert not hasattr(a, "cost")
    a.save(tmp_path / "demos.npz", card={"episodes": 3})
    c = Demonstrations.load(tmp_path / "demos.npz")
    np.testing.assert_array_equal(c.next_obs, a.next_obs)


def test_loading_bad_demonstrations_fails_clearly(tmp_path) -> None:
    with pytest.raises(FileNotFoundError, match="certify collect"):
        Demonstrations.load(tmp_path / "missing.npz")
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(ValueError, match="certify collect"):
        Demonstrations.load(bad)
    obj = tmp_path / "obj.npz"
    np.savez(obj, obs=np.array([object()], dtype=object))  # an object array needs pickle to load
    with pytest.raises(ValueError):
        Demonstrations.load(obj)


def test_constant_coordinates_are_centred_not_scaled() -> None:
    """A never-varying input must not get a huge gain (it would make every network brittle along it)."""
    from icrl.rl.policy import robust_std

    rng = np.random.default_rng(0)
    states = np.concatenate([rng.normal(0, 2, (500, 3)), np.full((500, 1), 0.7)], axis=1)
    np.testing.assert_allclose(robust_std(states.std(0))[3], 1.0)
    psi = ConstraintNet(4, (8,))
    psi.set_normalization(states)
    dyn = DynamicsModel(4, 1, (8,))
    dyn.set_normalization(states, rng.normal(0, 0.1, (500, 4)))
    for first in (psi.as_sequential()[0], dyn.as_sequential()[0]):
        w = first.weight.detach()
        assert float(w[:, 3].abs().max()) < 10 * float(w[:, :3].abs().max())


def _demos_with(next_obs: np.ndarray):
    from icrl.demonstrations import Demonstrations

    n = len(next_obs)
    return Demonstrations(obs=next_obs.copy(), actions=np.zeros((n, 1), np.float32), rewards=np.zeros(n, np.float32),
                          next_obs=next_obs, terminated=np.zeros(n, bool), episode=np.repeat(np.arange(2), n // 2))


def test_select_learner_takes_the_best_feasible_iterate(tmp_path) -> None:
    from icrl.icrl import select_learner

    psi = ConstraintNet(1, (4,))
    with torch.no_grad():  # ψ(s) = sigmoid(10 s): high for s > 0
        for p in psi.net.parameters():
            p.zero_()
        psi.net[0].weight[0, 0] = 1.0
        psi.net[-1].weight[0, 0] = 10.0
    expert = np.full((10, 1), -0.05, np.float32)  # slightly below the boundary
    demos = _demos_with(expert)
    levels = {1: -1.0, 2: 0.5, 3: -0.2}  # learner 2 is infeasible but has the best return
    returns = {1: 10.0, 2: 99.0, 3: 20.0}
    records = []
    for k, level in levels.items():
        (tmp_path / f"learner_{k}").mkdir()
        np.save(tmp_path / f"learner_{k}" / "states.npy", np.full((10, 1), level, np.float32))
        records.append({"epoch": k, "learner_return": returns[k]})
    chosen, info = select_learner(psi, demos, records, tmp_path, episodes_per_learner=2)
    assert chosen == 3 and info["any_feasible"]
    assert [r["feasible"] for r in info["learners"]] == [True, False, True]
    # no learner feasible -> the least ψ-cost one
    demos_strict = _demos_with(np.full((10, 1), -5.0, np.float32))
    chosen, info = select_learner(psi, demos_strict, records, tmp_path, episodes_per_learner=2)
    assert chosen == 1 and not info["any_feasible"]


def test_icrl_config_rejects_bad_values_with_the_field_name() -> None:
    from icrl.icrl import icrl_preset

    for env in envs.env_names():  # every preset is a valid configuration
        assert icrl_preset(env).env == env
        assert icrl_preset(env).psi_features == envs.get_spec(env).profile.psi_features
    for field, value in [("psi_norm", "learner"), ("learner_critic_warmup", -1), ("psi_reg", "l1"),
                         ("outer_epochs", 0), ("psi_features", (99,)), ("explorer_steps", -1)]:
        with pytest.raises(ValueError, match=field.split("_")[-1] if field == "psi_features" else field):
            icrl_preset("ball_run", **{field: value})


def _logit_slope(psi: ConstraintNet, states: np.ndarray) -> float:
    x = torch.as_tensor(states).requires_grad_(True)
    (g,) = torch.autograd.grad(psi.logits(x).sum(), x)
    return float(g.norm(dim=-1).max())


def test_grad_penalty_bounds_psi_slope_in_raw_units_and_still_separates() -> None:
    """Expert and learner 0.1 apart in x (raw units, std 0.02 each): unpenalised, ψ's logit becomes a steep step
    between them; with μ > 0 its slope on the data shrinks severalfold and ψ still ranks learner above expert.
    The normalisation (std ≈ 0.06) would hide a slope taken in normalised units by that factor."""
    rng = np.random.default_rng(5)
    expert = np.stack([rng.normal(-3.0, 0.02, 2000), rng.normal(0, 1, 2000)], 1).astype(np.float32)
    learner = np.stack([rng.normal(-2.9, 0.02, 2000), rng.normal(0, 1, 2000)], 1).astype(np.float32)
    slopes, gaps = {}, {}
    for mu in (0.0, 1e-2):
        torch.manual_seed(0)
        psi = ConstraintNet(2, (32, 32))
        psi.set_normalization(np.concatenate([expert, learner]))
        buf = LearnerBuffer()
        buf.add(learner)
        cfg = ConstraintUpdateConfig(epochs=40, batch_size=256, lr=3e-3, l2=0.01, reg="logits", grad_penalty=mu)
        update_constraint(psi, buf, expert, cfg, np.random.default_rng(0))
        slopes[mu] = _logit_slope(psi, np.concatenate([expert, learner]))
        gaps[mu] = separation(psi, [learner], expert)
    assert slopes[1e-2] < slopes[0.0] / 3, slopes
    assert gaps[1e-2] > 0.05, gaps
    with pytest.raises(ValueError, match="grad_penalty"):
        ConstraintUpdateConfig(grad_penalty=-1.0)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 4), st.booleans()), min_size=2, max_size=40))
def test_auc_rank_statistic_matches_the_pairwise_definition(rows) -> None:
    """Differential: the rank-statistic AUC against P(score_pos > score_neg) + ½ P(tie), counted pair by pair."""
    from certify.app.pipeline import _auc

    scores = np.array([float(s) for s, _ in rows])
    labels = np.array([y for _, y in rows])
    pos, neg = scores[labels], scores[~labels]
    if len(pos) == 0 or len(neg) == 0:
        assert np.isnan(_auc(scores, labels))
        return
    pairs = [(1.0 if p > n else 0.5 if p == n else 0.0) for p in pos for n in neg]
    assert _auc(scores, labels) == pytest.approx(np.mean(pairs), abs=1e-12)
