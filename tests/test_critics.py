"""Fitted-Q evaluation of a fixed policy: the critic matches Monte-Carlo returns on a known system."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from icrl.rl.critics import QFitConfig, collect_transitions, fit_q
from tests.analytic import PointMass1D


def test_fitted_q_matches_monte_carlo_returns() -> None:
    policy = lambda o: -o  # noqa: E731  (drives x to 0)
    gamma = 0.9
    data = collect_transitions(lambda: PointMass1D(max_episode_steps=40), policy, episodes=40, seed=0,
                               noise_stds=(0.0, 0.2, 0.5))
    q, metrics = fit_q(data, data.signals["reward"], policy,
                       QFitConfig(gamma=gamma, hidden=(32, 32), updates=3000, lr=1e-3, tau=0.02, seed=0))
    assert metrics["td_mse_over_var"] < 0.05
    # Monte-Carlo value of the noise-free policy from fresh starts, far from the end of the episode
    starts = np.linspace(0.3, 0.5, 5)
    mc = []
    for x0 in starts:
        x, ret, disc = x0, 0.0, 1.0
        for _ in range(200):  # truncation bootstraps, so Q estimates the infinite-horizon value
            x = x + 0.1 * np.clip(-x, -1, 1)
            ret += disc * -abs(x)
            disc *= gamma
        mc.append(ret)
    s = torch.tensor(starts, dtype=torch.float32)[:, None]
    with torch.no_grad():
        pred = q(s, policy(s)).numpy()
    np.testing.assert_allclose(pred, mc, atol=0.1 * np.abs(mc).max())


def test_fit_q_validates() -> None:
    data = collect_transitions(PointMass1D, lambda o: -o, episodes=2, seed=0)
    with pytest.raises(ValueError, match="rows"):
        fit_q(data, np.zeros(3), lambda o: -o, QFitConfig(updates=1))
    with pytest.raises(ValueError, match="gamma"):
        QFitConfig(gamma=1.0)
