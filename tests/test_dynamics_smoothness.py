"""f̂'s smoothness options: off by default (today's fit, bit for bit); the Jacobian penalty does smooth, and the
bound-width penalty narrows a sound interval bound."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from certify.app.cli import cli
from icrl.dynamics import (DynamicsConfig, bound_width_penalty, fit_dynamics, jacobian_penalty,
                           residual_jacobian)
from icrl.interval import interval_bounds


def _problem(seed: int = 3) -> tuple[np.ndarray, ...]:
    """240 transitions of a 3-D state (one coordinate nearly constant) and a 2-D action, 12 episodes."""
    rng = np.random.default_rng(seed)
    s = rng.normal(size=(240, 3))
    s[:, 2] *= 0.004
    a = rng.uniform(-1, 1, size=(240, 2))
    s2 = s + 0.1 * np.tanh(2 * s[:, :1] * a[:, :1]) + 0.01 * rng.normal(size=(240, 3))
    return s, a, s2, np.repeat(np.arange(12), 20)


def _probe_outputs(model: torch.nn.Module) -> torch.Tensor:
    probe = torch.as_tensor(np.random.default_rng(9).normal(size=(4, 5)), dtype=torch.float32)
    with torch.no_grad():
        return model(probe[:, :3], probe[:, 3:])


#: f̂ on the probe points after the fit of :func:`test_penalty_zero_is_todays_fit`, computed with the
#: dynamics module of commit ee0c862 (before the smoothness options existed), torch 2.13, one thread.
_BEFORE_OPTIONS = [
    [-0.800940215587616, 0.21317249536514282, -1.71746027469635],
    [-0.4481362998485565, 0.4662345349788666, 0.31660187244415283],
    [-2.016411781311035, 1.3989723920822144, -0.08556360006332397],
    [0.283969908952713, -0.6210582852363586, 1.4601017236709595],
]


def test_penalty_zero_is_todays_fit() -> None:
    torch.set_num_threads(1)
    s, a, s2, ep = _problem()
    base = dict(hidden=(16, 16), epochs=5, batch_size=32, seed=1)
    default, info = fit_dynamics(s, a, s2, ep, DynamicsConfig(**base))
    # μ = 0 ignores the noise setting, and a zero floor is no floor: the same weights, bit for bit
    off, info_off = fit_dynamics(s, a, s2, ep, DynamicsConfig(**base, jacobian_penalty=0.0, jacobian_noise=0.7,
                                                              min_state_std=0.0))
    for (k, v), (k2, v2) in zip(default.state_dict().items(), off.state_dict().items()):
        assert k == k2 and torch.equal(v, v2), k
    assert info == info_off and "val_jacobian_frobenius_sq" not in info
    torch.testing.assert_close(_probe_outputs(default), torch.tensor(_BEFORE_OPTIONS), rtol=1e-5, atol=1e-6)


def test_penalty_lowers_the_jacobian() -> None:
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    s = rng.normal(size=(400, 2))
    a = rng.uniform(-1, 1, size=(400, 1))
    s2 = s + 0.2 * np.tanh(8 * s[:, :1]) * a + 0.02 * rng.normal(size=(400, 2))  # steep in s_0 near 0
    ep = np.repeat(np.arange(20), 20)
    x_s, x_a = torch.as_tensor(s, dtype=torch.float32), torch.as_tensor(a, dtype=torch.float32)
    norms = {}
    for mu in (0.0, 30.0):
        model, _ = fit_dynamics(s, a, s2, ep, DynamicsConfig(hidden=(32, 32), epochs=40, batch_size=64, seed=0,
                                                             jacobian_penalty=mu))
        norms[mu] = float(residual_jacobian(model, x_s, x_a).detach().pow(2).sum((1, 2)).mean())
    assert norms[30.0] < 0.5 * norms[0.0], norms


def test_hutchinson_estimate_is_unbiased() -> None:
    torch.manual_seed(0)
    s, a, s2, ep = _problem()
    model, _ = fit_dynamics(s, a, s2, ep, DynamicsConfig(hidden=(16, 16), epochs=2, seed=0))
    x_s, x_a = torch.as_tensor(s[:50], dtype=torch.float32), torch.as_tensor(a[:50], dtype=torch.float32)
    exact = float(residual_jacobian(model, x_s, x_a).detach().pow(2).sum((1, 2)).mean())
    gen = torch.Generator().manual_seed(0)
    estimate = np.mean([float(jacobian_penalty(model, x_s, x_a, 0.0, gen)) for _ in range(400)])
    assert estimate == pytest.approx(exact, rel=0.05)


def test_floor_on_the_state_scale() -> None:
    s, a, s2, ep = _problem()
    model, _ = fit_dynamics(s, a, s2, ep, DynamicsConfig(hidden=(8,), epochs=1, min_state_std=0.5))
    assert float(model.s_std.min()) >= 0.5


@pytest.mark.parametrize("field", ["jacobian_penalty", "jacobian_noise", "min_state_std"])
@pytest.mark.parametrize("value", [-1.0, float("nan"), float("inf")])
def test_bad_smoothness_settings(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=field):
        DynamicsConfig(**{field: value})


def test_cli_rejects_a_negative_penalty(tmp_path) -> None:
    result = CliRunner().invoke(cli, ["train", "dynamics", "--env", "ball_circle", "--jacobian-penalty", "-1",
                                      "--out", str(tmp_path / "x")])
    assert result.exit_code == 2
    assert not (tmp_path / "x").exists()


# -- the bound-width penalty ---------------------------------------------------------------------------------------
def test_bound_penalty_off_is_todays_fit() -> None:
    torch.set_num_threads(1)
    s, a, s2, ep = _problem()
    base = dict(hidden=(16, 16), epochs=5, batch_size=32, seed=1)
    off, info = fit_dynamics(s, a, s2, ep, DynamicsConfig(**base, bound_penalty=0.0, bound_radius=0.3))
    assert "val_bound_width" not in info
    torch.testing.assert_close(_probe_outputs(off), torch.tensor(_BEFORE_OPTIONS), rtol=1e-5, atol=1e-6)


def test_bound_penalty_changes_the_fit_and_narrows_the_bound() -> None:
    torch.set_num_threads(1)
    s, a, s2, ep = _problem()
    base = dict(hidden=(16, 16), epochs=20, batch_size=32, seed=1, bound_radius=0.2)
    plain, _ = fit_dynamics(s, a, s2, ep, DynamicsConfig(**base))
    tight, info = fit_dynamics(s, a, s2, ep, DynamicsConfig(**base, bound_penalty=1.0))
    assert not torch.equal(_probe_outputs(plain), _probe_outputs(tight))
    x_s, x_a = torch.as_tensor(s, dtype=torch.float32), torch.as_tensor(a, dtype=torch.float32)
    a_std = torch.as_tensor(a.std(0), dtype=torch.float32)
    with torch.no_grad():
        widths = [float(bound_width_penalty(m, x_s, x_a, 0.2, a_std)) for m in (plain, tight)]
    assert widths[1] < 0.8 * widths[0], widths
    assert info["val_bound_width"] > 0


@pytest.mark.parametrize("act", [torch.nn.Tanh, torch.nn.ReLU])
def test_interval_bound_is_sound_and_differentiable(act: type[torch.nn.Module]) -> None:
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(5, 12), act(), torch.nn.Linear(12, 12), act(), torch.nn.Linear(12, 3))
    center = torch.randn(7, 5)
    radius = 0.3 * torch.rand(7, 5)
    lo, up = interval_bounds(net, center, radius)
    with torch.no_grad():
        for _ in range(50):  # random points and corners of each box stay inside the bounds
            u = 2 * torch.rand(7, 5) - 1
            for x in (center + radius * u, center + radius * u.sign()):
                y = net(x)
                assert bool((y >= lo - 1e-6).all() and (y <= up + 1e-6).all())
    assert bool((up - lo >= 0).all())
    width = (up - lo).mean()
    width.backward()
    grads = [p.grad for p in net.parameters()]
    assert all(g is not None and bool(torch.isfinite(g).all()) for g in grads)
    assert any(float(g.abs().sum()) > 0 for g in grads)
    # a zero radius is the point itself
    lo0, up0 = interval_bounds(net, center, torch.zeros(7, 5))
    torch.testing.assert_close(lo0, net(center))
    torch.testing.assert_close(up0, net(center))


def test_penalty_box_is_in_data_stds() -> None:
    """The penalty's box on f̂'s raw inputs is R·σ_s (states), R·σ_a (actions): sampled raw points stay inside."""
    torch.manual_seed(1)
    s, a, s2, ep = _problem()
    model, _ = fit_dynamics(s, a, s2, ep, DynamicsConfig(hidden=(16, 16), epochs=3, seed=0))
    x_s, x_a = torch.as_tensor(s[:20], dtype=torch.float32), torch.as_tensor(a[:20], dtype=torch.float32)
    a_std, radius = torch.as_tensor(a.std(0), dtype=torch.float32), 0.5
    center = torch.cat([(x_s - model.s_mean) / model.s_std, x_a], dim=-1)
    half = radius * torch.cat([torch.ones(3), a_std]).expand_as(center)
    lo, up = interval_bounds(model.net, center, half)
    with torch.no_grad():
        for _ in range(30):
            ds = radius * model.s_std * (2 * torch.rand(20, 3) - 1)
            da = radius * a_std * (2 * torch.rand(20, 2) - 1)
            g = model.normalized_delta(x_s + ds, x_a + da)
            assert bool((g >= lo - 1e-5).all() and (g <= up + 1e-5).all())
        assert float(bound_width_penalty(model, x_s, x_a, radius, a_std)) == pytest.approx(float((up - lo).mean()))


@pytest.mark.parametrize(("field", "value"), [("bound_penalty", -1.0), ("bound_penalty", float("nan")),
                                              ("bound_radius", 0.0), ("bound_radius", -0.1),
                                              ("bound_radius", float("inf"))])
def test_bad_bound_settings(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=field):
        DynamicsConfig(**{field: value})


def test_interval_bound_rejects_unknown_layers() -> None:
    with pytest.raises(TypeError, match="Dropout"):
        interval_bounds(torch.nn.Sequential(torch.nn.Linear(2, 2), torch.nn.Dropout()), torch.zeros(1, 2),
                        torch.ones(1, 2))
