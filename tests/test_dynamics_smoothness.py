"""f̂'s smoothness options: off by default (today's fit, bit for bit), and the Jacobian penalty does smooth."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from certify.cli import cli
from icrl.dynamics import DynamicsConfig, fit_dynamics, jacobian_penalty, residual_jacobian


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
