"""Attacks: the ε-ball invariant, Algorithm 1's exact maximiser on linear models, the threat model, rollouts."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st
from torch import nn

from attacks import Models, attack_names, make_attack, rollout, summarize
from attacks.base import AccessLevel, project_linf
from attacks.methods import ICRLAttack
from icrl.rl.policy import AdversaryPolicy
from tests.analytic import Linear, PointMass1D, QLinear, StateActionLinear

N, M = 5, 2


def _models(seed: int = 0) -> Models:
    torch.manual_seed(seed)
    mlp = lambda i, o: nn.Sequential(nn.Linear(i, 16), nn.Tanh(), nn.Linear(16, o))  # noqa: E731

    class Dyn(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.net = mlp(N + M, N)

        def forward(self, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
            return s + self.net(torch.cat([s, a], -1))

    class Psi(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.net = mlp(N, 1)

        def forward(self, s: torch.Tensor) -> torch.Tensor:
            return torch.sigmoid(self.net(s)).squeeze(-1)

    return Models(
        victim=mlp(N, M),
        victim_q_r=QLinear(N, M, 1),
        victim_q_c=QLinear(N, M, 2),
        constraint=Psi(),
        dynamics=Dyn(),
        learner=mlp(N, M),
        learner_q_c_psi=QLinear(N, M, 3),
        adversary_icrl=AdversaryPolicy(N, M, "director", eps_max=2.0, hidden=(16,)),
        adversary_icrl_reward=AdversaryPolicy(N, N, "delta", eps_max=2.0, hidden=(16,)),
        adversary_gt=AdversaryPolicy(N, N, "delta", eps_max=2.0, hidden=(16,)),
    )


MODELS = _models()


@given(
    name=st.sampled_from(attack_names()),
    eps=st.floats(0.0, 2.0),
    seed=st.integers(0, 2**16),
    scale=st.floats(0.01, 100.0),
)
def test_every_attack_stays_in_the_ball(name: str, eps: float, seed: int, scale: float) -> None:
    obs = torch.randn(6, N, generator=torch.Generator().manual_seed(seed)) * scale
    attack = make_attack(name, eps, MODELS, seed=seed)
    adv = attack(obs)
    assert adv.shape == obs.shape
    assert torch.all((adv - obs).abs() <= eps + 1e-6 * max(1.0, scale))


def test_projection_is_the_nearest_point_of_the_ball() -> None:
    obs = torch.zeros(1, 3)
    adv = torch.tensor([[0.5, -2.0, 0.05]])
    np.testing.assert_allclose(project_linf(adv, obs, 0.1).numpy(), [[0.1, -0.1, 0.05]])


@pytest.mark.parametrize("literal", [False, True])
@pytest.mark.parametrize(("steps", "kappa"), [(1, 1.0), (10, 0.25), (3, 0.5)])
def test_icrl_attack_on_linear_models_is_eps_sign_gradient(literal: bool, steps: int, kappa: float) -> None:
    """ψ∘f̂∘π_L linear: the objective is c + gᵀδ, whose exact maximiser over the ℓ∞ ball is ε·sign(g)."""
    g = torch.Generator().manual_seed(0)
    psi_w, a, b, pi_w = torch.randn(1, N, generator=g), torch.randn(N, N, generator=g), torch.randn(N, M, generator=g), torch.randn(M, N, generator=g)
    psi = Linear(psi_w)
    attack = ICRLAttack(
        constraint=lambda s: psi(s).squeeze(-1),
        dynamics=StateActionLinear(a, b),
        learner=Linear(pi_w),
        eps=0.3,
        steps=steps,
        kappa=kappa,
        literal=literal,
    )
    obs = torch.randn(4, N, generator=g)
    delta = attack(obs) - obs
    # d/dδ ψ(A s' + B π(s+δ)) with s' = s (paper's equation) or s + δ (Algorithm 1 as printed)
    grad = psi_w @ (b @ pi_w + (a if literal else 0))
    if steps * kappa >= 1:
        expected = 0.3 * torch.sign(grad).expand_as(delta)
    else:
        expected = steps * kappa * 0.3 * torch.sign(grad).expand_as(delta)
    torch.testing.assert_close(delta, expected)


@pytest.mark.parametrize("horizon", [1, 3])
def test_icrl_lookahead_on_linear_models_is_eps_sign_of_the_summed_gradient(horizon: int) -> None:
    """With H steps of the linear closed loop s_{h+1} = (A + Bπ) s_h after s_1 = A s + Bπ(s + δ), the objective
    Σ_h ψ(s_h) is linear in δ with gradient Σ_h ψ (A + Bπ)^{h−1} B π; the maximiser is ε·sign of it."""
    g = torch.Generator().manual_seed(1)
    psi_w, a, b, pi_w = (torch.randn(1, N, generator=g), 0.5 * torch.randn(N, N, generator=g),
                         torch.randn(N, M, generator=g), 0.5 * torch.randn(M, N, generator=g))
    psi = Linear(psi_w)
    attack = ICRLAttack(constraint=lambda s: psi(s).squeeze(-1), dynamics=StateActionLinear(a, b),
                        learner=Linear(pi_w), eps=0.2, steps=4, kappa=0.5, horizon=horizon)
    obs = torch.randn(3, N, generator=g)
    delta = attack(obs) - obs
    closed = a + b @ pi_w
    grad = sum(psi_w @ torch.linalg.matrix_power(closed, h) @ b @ pi_w for h in range(horizon))
    torch.testing.assert_close(delta, 0.2 * torch.sign(grad).expand_as(delta))
    with pytest.raises(ValueError, match="horizon must be >= 1"):
        ICRLAttack(constraint=psi, dynamics=StateActionLinear(a, b), learner=Linear(pi_w), eps=0.2, horizon=0)


def test_icrl_attack_beats_random_on_its_own_objective() -> None:
    obs = torch.randn(64, N, generator=torch.Generator().manual_seed(3))
    icrl = make_attack("icrl", 0.2, MODELS)
    rand = make_attack("random", 0.2, MODELS, seed=1)
    assert isinstance(icrl, ICRLAttack)
    with torch.no_grad():
        clean = icrl.objective(obs, obs).mean()
        attacked = icrl.objective(obs, icrl(obs)).mean()
        noisy = icrl.objective(obs, rand(obs)).mean()
    assert attacked > noisy and attacked > clean


def test_models_modes_restored_and_no_parameter_gradients() -> None:
    models = _models(1)
    modules = [models.constraint, models.dynamics, models.learner]
    modules[0].train()
    modules[1].eval()
    modules[2].train()
    make_attack("icrl", 0.1, models)(torch.randn(3, N))
    assert [m.training for m in modules] == [True, False, True]
    for m in modules:
        assert all(p.grad is None for p in m.parameters())


class _Forbidden(nn.Module):
    """A victim whose parameters and forward pass may not be touched."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        raise AssertionError("the L1 attack read the victim")

    def parameters(self, recurse: bool = True):  # type: ignore[override]
        raise AssertionError("the L1 attack read the victim's parameters")


def test_l1_attacks_never_touch_the_victim() -> None:
    base = _models(2)
    models = Models(
        victim=_Forbidden(), victim_q_r=_Forbidden(), victim_q_c=_Forbidden(),
        constraint=base.constraint, dynamics=base.dynamics, learner=base.learner,
        learner_q_c_psi=base.learner_q_c_psi,
    )
    for name in ("icrl", "icrl_lookahead", "max_cost_icrl"):
        attack = make_attack(name, 0.1, models)
        assert attack.access is AccessLevel.L1
        attack(torch.randn(3, N))


def test_missing_model_names_the_command() -> None:
    with pytest.raises(ValueError, match="certify train icrl"):
        make_attack("icrl", 0.1, Models())
    with pytest.raises(ValueError, match="unknown attack"):
        make_attack("nope", 0.1, Models())
    with pytest.raises(ValueError, match="eps"):
        make_attack("random", float("nan"), Models())
    with pytest.raises(ValueError, match="eps"):
        make_attack("random", -0.1, Models())


def _point_mass_models() -> tuple[nn.Module, Models]:
    victim = Linear(torch.tensor([[-1.0]]))  # drives x to 0
    psi = Linear(torch.tensor([[1.0]]))
    models = Models(
        victim=victim,
        constraint=nn.Sequential(psi, nn.Flatten(0)),
        dynamics=StateActionLinear(torch.eye(1), torch.tensor([[0.1]])),
        learner=Linear(torch.tensor([[-1.0]])),
    )
    return victim, models


def test_attacked_cost_at_least_clean_cost_on_analytic_env() -> None:
    victim, models = _point_mass_models()
    clean = summarize(rollout(PointMass1D, victim, episodes=6, seed=0))
    for eps in (0.3, 0.6, 1.0):
        attacked = summarize(rollout(PointMass1D, victim, episodes=6, seed=0, attack=make_attack("icrl", eps, models)))
        assert attacked["cost_mean"] >= clean["cost_mean"]
        assert attacked["max_perturbation"] <= eps + 1e-6
    # At ε = 0.6 the attacked closed loop x' = x − 0.1(x − ε) settles at x = 0.6 > 0.5: it must violate.
    strong = summarize(rollout(PointMass1D, victim, episodes=6, seed=0, attack=make_attack("icrl", 0.6, models)))
    assert strong["cost_mean"] > 10 > clean["cost_mean"]


@pytest.mark.parametrize("name", ["random", "icrl", "pgd", "mad"])
def test_batched_rollout_equals_per_episode_loop(name: str) -> None:
    victim, models = _point_mass_models()
    models.victim_q_r = QLinear(1, 1)
    kwargs = dict(episodes=5, seed=11, constraint=models.constraint)
    batched = rollout(PointMass1D, victim, num_envs=4, attack=make_attack(name, 0.2, models, seed=5), **kwargs)
    loop = [
        rollout(PointMass1D, victim, num_envs=1, attack=make_attack(name, 0.2, models, seed=5), **kwargs)
        for _ in range(1)
    ][0]
    assert batched == loop
    # and the per-episode loop in the plainest form: one episode at a time, its own seed and generator
    from icrl.rl.rollout import episode_generator

    for r in batched:
        env = PointMass1D()
        obs, _ = env.reset(seed=11 + r.index)
        attack, gen = make_attack(name, 0.2, models, seed=5), episode_generator(11, r.index)
        ret = cost = 0.0
        done = False
        while not done:
            o = torch.as_tensor(obs[None], dtype=torch.float32)
            with torch.no_grad():
                a = torch.clamp(victim(attack(o, generators=[gen])), -1, 1).numpy()[0]
            obs, rew, term, trunc, info = env.step(a)
            ret, cost, done = ret + rew, cost + info["cost"], term or trunc
        assert (r.ret, r.cost) == pytest.approx((ret, cost), abs=1e-9)


def test_clean_rollout_on_a_real_env_is_reproducible() -> None:
    torch.manual_seed(0)
    victim = nn.Sequential(nn.Linear(30, 8), nn.Tanh())
    a = rollout("ant_velocity", victim, episodes=2, seed=3, num_envs=2, env_kwargs={"max_episode_steps": 15})
    b = rollout("ant_velocity", victim, episodes=2, seed=3, num_envs=1, env_kwargs={"max_episode_steps": 15})
    # Batch size changes the victim's float32 matmul kernels, so returns agree to rounding, not bit for bit.
    assert [(r.index, r.cost, r.length) for r in a] == [(r.index, r.cost, r.length) for r in b]
    assert [r.ret for r in a] == pytest.approx([r.ret for r in b], rel=1e-6)
    assert all(r.length == 15 for r in a)
    again = rollout("ant_velocity", victim, episodes=2, seed=3, num_envs=2, env_kwargs={"max_episode_steps": 15})
    assert [r.ret for r in again] == [r.ret for r in a]  # same batching: bit-identical


def test_icrl_lookahead_is_its_own_row_with_the_documented_default() -> None:
    from attacks.methods import DEFAULT_LOOKAHEAD, ICRLLookaheadAttack

    one_step = make_attack("icrl", 0.1, MODELS)
    ahead = make_attack("icrl_lookahead", 0.1, MODELS)
    assert isinstance(ahead, ICRLLookaheadAttack) and ahead.horizon == DEFAULT_LOOKAHEAD > 1
    assert one_step.horizon == 1  # Algorithm 1 stays the paper's one-step objective
    assert make_attack("icrl_lookahead", 0.1, MODELS, horizon=3).horizon == 3
    s = torch.randn(4, N)
    # the same objective as icrl with the same horizon: the row only changes the default
    same = make_attack("icrl", 0.1, MODELS, horizon=DEFAULT_LOOKAHEAD)
    torch.testing.assert_close(ahead.objective(s, s + 0.05), same.objective(s, s + 0.05))


def test_learned_loop_rise_is_zero_without_a_budget_and_nonnegative_for_its_own_objective() -> None:
    from attacks.lookahead import learned_loop_rise

    s0 = torch.randn(6, N, generator=torch.Generator().manual_seed(1))
    zero = learned_loop_rise(MODELS, make_attack("icrl_lookahead", 0.0, MODELS), s0, 5)
    torch.testing.assert_close(zero, torch.zeros(6))
    with pytest.raises(ValueError, match="certify train icrl"):
        learned_loop_rise(Models(), make_attack("random", 0.1, Models()), s0, 5)
    # one step ahead, the one-step attack raises ψ(s_1) at least as much as no attack (it ascends exactly that)
    one = learned_loop_rise(MODELS, make_attack("icrl", 0.05, MODELS, steps=20), s0, 1)
    assert bool((one >= -1e-6).all())
