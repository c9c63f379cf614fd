"""Branch and bound on the δ-box (:mod:`certify.propagation.branch`) and the split budget that switches it on.

Layers: invariants (the leaves tile the box, every leaf's bound is above every rise sampled in its leaf and the
whole bound above the sequence attack's; splitting never loosens), differential (the root is exactly
``propagation_rise``; a split budget of 0 changes nothing), and the CLI option reaching the configuration.
"""

from __future__ import annotations

import math

import pytest
import torch
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st
from torch import nn

from certify.app import cli as cli_module
from certify.certificate import CertificateConfig, propagation_rise
from certify.propagation.branch import branch_and_bound_rise
from certify.sequence_attack import sequence_attack
from tests.test_propagation import _tiny_loop


@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 2**16), eps=st.floats(0.02, 0.4), horizon=st.integers(1, 4),
       split_steps=st.sampled_from([None, 1]), branching=st.sampled_from(["gradient", "coefficient"]),
       leaf_bound=st.sampled_from(["plain", "difference"]))
def test_every_leaf_bound_holds_on_its_leaf_and_the_leaves_tile_the_box(seed: int, eps: float, horizon: int,
                                                                        split_steps: int | None, branching: str,
                                                                        leaf_bound: str) -> None:
    """Sampled δ-sequences in each leaf never rise above that leaf's bound, the leaves' volumes add up to the
    box's (halving keeps them disjoint, so they tile it), and the attack's rise is below the whole bound; with
    leaves bounded on the plain loop or on its difference graph (around each leaf's centre, from the parent's
    intervals shifted by the reference's move)."""
    loop = _tiny_loop(seed, 3, 1, nn.Tanh)
    s0 = torch.randn(2, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(seed))
    res = branch_and_bound_rise(loop, s0, eps, horizon, budget=60.0, batch=4, split_steps=split_steps, max_rounds=4,
                               branching=branching, leaf_bound=leaf_bound)
    assert res.rounds == 4
    for b in range(2):  # a state certified at 0 or below is not split; every other one is
        leaves = int((res.owner == b).sum())
        assert leaves == 1 if float(res.root[b]) <= 0 else leaves > 1, (b, leaves, res.root)
    assert bool((res.rise <= res.root + 1e-12).all())
    for b in range(2):
        mine = res.owner == b
        volume = (res.radii[mine] / eps).log2().sum((1, 2)).exp2().sum()
        assert float(volume) == pytest.approx(1.0, rel=1e-12)
        assert float(res.bounds[mine].max()) == float(res.rise[b])
    gen = torch.Generator().manual_seed(seed + 1)
    L = res.owner.numel()
    for _ in range(20):
        u = torch.rand(res.centers.shape, dtype=torch.float64, generator=gen) * 2 - 1
        u = torch.where(torch.rand(res.centers.shape, generator=gen, dtype=torch.float64) < 0.5, u.sign(), u)
        deltas = res.centers + u * res.radii
        rise = loop.rise(s0[res.owner], deltas)
        assert bool((rise <= res.bounds + 1e-9).all()), (rise - res.bounds).max()
    assert L == sum(res.leaves)
    for _ in range(50):  # every point of the box lies in one of its state's leaves
        point = (torch.rand(res.centers.shape[1:], dtype=torch.float64, generator=gen) * 2 - 1) * eps
        inside = ((point - res.centers).abs() <= res.radii + 1e-15).flatten(1).all(1)
        for b in range(2):
            assert bool(inside[res.owner == b].any())
    found = sequence_attack(loop, s0, eps, horizon, iterations=15, restarts=4, seed=seed).rise
    assert bool((found <= res.rise + 1e-9).all()), (found, res.rise)


def test_the_root_is_the_unsplit_propagation_and_budget_zero_changes_nothing() -> None:
    """Differential: B&B's root bound is propagation_rise's bit for bit, and a split budget of 0 leaves the
    propagation exactly as it was (no round runs)."""
    loop = _tiny_loop(3, 3, 2, nn.Tanh)
    s0 = torch.randn(3, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(3))
    plain, crown, _ = propagation_rise(loop, s0, 0.1, 4, 0.0, CertificateConfig(threads=1))
    zero, crown0, _ = propagation_rise(loop, s0, 0.1, 4, 0.0, CertificateConfig(threads=1, split_budget=0.0))
    assert torch.equal(plain, zero) and torch.equal(crown, crown0)
    res = branch_and_bound_rise(loop, s0, 0.1, 4, budget=0.0)
    assert res.rounds == 0 and res.leaves == [1, 1, 1]
    assert torch.equal(res.root, plain) and torch.equal(res.rise, plain)


def test_with_difference_leaves_the_root_is_the_difference_propagation_and_splitting_pays() -> None:
    """Differential: with ``difference=True`` the split's root is the difference propagation's bound (the same
    graph around δ = 0, less an exact rollout's offset of 0), and a split budget tightens it on a curved loop
    where the sampled rises stay below."""
    loop = _tiny_loop(5, 3, 1, nn.Tanh)
    s0 = torch.randn(2, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(5))
    eps, T = 0.3, 3
    diff, _, _ = propagation_rise(loop, s0, eps, T, 0.0, CertificateConfig(threads=1, difference=True))
    res = branch_and_bound_rise(loop, s0, eps, T, budget=60.0, max_rounds=3, leaf_bound="difference")
    assert torch.allclose(res.root, diff, rtol=0, atol=1e-12), (res.root, diff)
    assert bool((res.rise < diff - 1e-6).any()), (res.rise, diff)
    split, root, _ = propagation_rise(loop, s0, eps, T, 0.0, CertificateConfig(threads=1, difference=True,
                                                                              split_budget=0.5))
    assert torch.allclose(root, diff, rtol=0, atol=1e-12) and bool((split <= root).all())
    found = sequence_attack(loop, s0, eps, T, iterations=20, restarts=4, seed=0).rise
    assert bool((found <= res.rise + 1e-9).all()) and bool((found <= split + 1e-9).all())


def test_a_split_budget_never_loosens_and_pays_on_a_curved_loop() -> None:
    """A budget > 0 gives a bound ≤ the unsplit one in every state, strictly below it in some (at a budget where
    CROWN's relaxations are loose), and still above the attack's rise."""
    loop = _tiny_loop(5, 3, 1, nn.Tanh)
    s0 = torch.randn(2, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(5))
    eps, T = 0.3, 3
    plain, _, _ = propagation_rise(loop, s0, eps, T, 0.0, CertificateConfig(threads=1))
    split, _, _ = propagation_rise(loop, s0, eps, T, 0.0, CertificateConfig(threads=1, split_budget=1.0))
    assert bool((split <= plain).all())
    assert bool((split < plain - 1e-6).any()), (split, plain)
    found = sequence_attack(loop, s0, eps, T, iterations=20, restarts=4, seed=0).rise
    assert bool((found <= split + 1e-9).all())


@pytest.mark.parametrize("bad", [dict(budget=-1.0), dict(budget=math.inf), dict(budget=1.0, batch=1),
                                 dict(budget=1.0, split_steps=0), dict(budget=1.0, max_rounds=-1),
                                 dict(budget=1.0, branching="random"), dict(budget=1.0, leaf_bound="joint")])
def test_bad_arguments_are_refused_with_the_fix(bad: dict) -> None:
    loop = _tiny_loop(0, 3, 1, nn.Tanh)
    with pytest.raises(ValueError, match="must be"):
        branch_and_bound_rise(loop, torch.zeros(1, 3, dtype=torch.float64), 0.1, 2, **bad)
    with pytest.raises(ValueError, match="split_budget"):
        CertificateConfig(split_budget=-1.0)


@pytest.mark.parametrize("command", ["bound", "budget"])
def test_the_cli_passes_split_budget_to_the_configuration(command: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """``--split-budget S`` reaches the CertificateConfig of ``certify bound`` and ``certify budget``; a negative
    one is refused in one line with exit 2."""
    seen: list[CertificateConfig] = []

    def fake(*args: object, config: CertificateConfig, **kwargs: object) -> dict:
        seen.append(config)
        raise SystemExit(0)

    monkeypatch.setattr(cli_module, f"{command}_report", fake)
    monkeypatch.setattr(cli_module, "_preload", lambda *a, **k: None)
    extra = ["--target-cost", "1"] if command == "budget" else []
    result = CliRunner().invoke(cli_module.cli, [command, "--env", "ball_circle", *extra, "--split-budget", "7.5"])
    assert result.exit_code == 0, result.output
    assert [c.split_budget for c in seen] == [7.5]
    result = CliRunner().invoke(cli_module.cli, [command, "--env", "ball_circle", *extra, "--split-budget", "7.5",
                                                 "--difference"])
    assert result.exit_code == 0, result.output
    assert [(c.split_budget, c.difference) for c in seen[1:]] == [(7.5, True)]
    result = CliRunner().invoke(cli_module.cli, [command, "--env", "ball_circle", *extra, "--split-budget", "-1"])
    assert result.exit_code == 2 and "split-budget" in result.output


def test_with_optimised_slopes_the_split_budget_still_applies() -> None:
    """With α-CROWN on, the propagation is min(α-CROWN's, branch and bound's): never above either alone."""
    loop = _tiny_loop(5, 3, 1, nn.Tanh)
    s0 = torch.randn(2, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(5))
    alpha, _, _ = propagation_rise(loop, s0, 0.3, 3, 0.0, CertificateConfig(threads=1, alpha_steps=3))
    both, _, _ = propagation_rise(loop, s0, 0.3, 3, 0.0, CertificateConfig(threads=1, alpha_steps=3, split_budget=1.0))
    split = branch_and_bound_rise(loop, s0, 0.3, 3, budget=1.0).rise
    assert bool((both <= alpha).all()) and bool((both < alpha - 1e-6).any()), (both, alpha)
    assert bool((both <= torch.maximum(split, alpha)).all())


def test_the_one_step_rows_over_data_states_are_not_split(monkeypatch: pytest.MonkeyPatch) -> None:
    """OneStepPropagationCertifier runs its many chunks without the split budget (which would be paid per chunk);
    the multi-step propagation does use it."""
    import certify.certificate as certificate
    from certify.certifier import OneStepPropagationCertifier
    from certify.parallel import Executor
    from certify.threat import Threat

    calls: list[float] = []
    real = certificate.branch_and_bound_rise

    def counting(*args: object, **kwargs: object) -> object:
        calls.append(float(args[4]))
        return real(*args, **kwargs)

    monkeypatch.setattr(certificate, "branch_and_bound_rise", counting)
    loop = _tiny_loop(0, 3, 1, nn.Tanh)
    states = torch.randn(6, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    config = CertificateConfig(threads=1, attack_iterations=5, split_budget=0.5, executor=Executor(chunk=2))
    OneStepPropagationCertifier(loop, states, config).rise(Threat("linf", 0.1, 3), 1)
    assert calls == []
    propagation_rise(loop, states[:2], 0.1, 2, 0.0, config)
    assert calls == [0.5]
