"""The one-step propagation certificate beside Lemma 2, and the answer ``certify bound`` ends with: the largest ε
certified below C = 10 % of the cap at the profile's horizon, beside the least ε at which the attack reaches C."""

from __future__ import annotations

import dataclasses
import json

import pytest
import torch
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st
from torch import nn

import envs
from certify.app import analysis
from certify.app.cli import cli
from certify.certificate import CertificateConfig, certify_loop, found_rise
from certify.certifier import CERTIFIERS, ONE_STEP_STATES, OneStepPropagationCertifier
from certify.closed_loop import ClosedLoop
from certify.parallel import Executor
from certify.threat import Threat


def _loop(seed: int = 0, n: int = 4, m: int = 2) -> ClosedLoop:
    torch.manual_seed(seed)
    policy = nn.Sequential(nn.Linear(n, 16), nn.Tanh(), nn.Linear(16, m))
    dynamics = nn.Sequential(nn.Linear(n + m, 16), nn.Tanh(), nn.Linear(16, n))
    constraint = nn.Sequential(nn.Linear(n, 16), nn.Tanh(), nn.Linear(16, 1), nn.Sigmoid())
    return ClosedLoop.from_networks(policy, dynamics, constraint, action_low=[-1, -1], action_high=[1, 1])


CONFIG = CertificateConfig(threads=1, attack_iterations=20)


@settings(max_examples=8, deadline=None)
@given(st.integers(0, 10_000), st.floats(1e-3, 0.3))
def test_one_step_certificate_holds_against_every_perturbation_tried(seed: int, eps: float) -> None:
    loop = _loop(seed)
    states = torch.randn(10, 4, dtype=torch.float64, generator=torch.Generator().manual_seed(seed))
    chunked = dataclasses.replace(CONFIG, executor=Executor(chunk=3))
    answer = OneStepPropagationCertifier(loop, states, chunked).rise(Threat("linf", eps, 4), 1)
    per = torch.tensor(answer.per_state, dtype=torch.float64)
    gen = torch.Generator().manual_seed(seed + 1)
    corners = (torch.randint(0, 2, (64, 10, 1, 4), generator=gen) * 2 - 1).double() * eps
    tried = torch.stack([loop.rise(states, d) for d in corners]).max(0).values
    assert bool((tried <= per + 1e-9).all())
    assert bool((answer.details["found"] <= per + 1e-9).all())
    assert bool((per <= loop.trivial_cap(states, 1) + 1e-12).all())
    whole = certify_loop(loop, states, eps, 1, dataclasses.replace(CONFIG, executor=Executor(chunk=0)),
                         attack=False).certified  # chunks change nothing
    assert torch.allclose(per, whole, rtol=1e-9, atol=1e-12)


def test_one_step_certificate_refuses_other_horizons_and_missing_states() -> None:
    loop = _loop()
    with pytest.raises(ValueError, match="horizon 1"):
        OneStepPropagationCertifier(loop, torch.zeros(2, 4)).rise(Threat("linf", 0.1, 4), 2)
    with pytest.raises(ValueError, match="data_states"):
        OneStepPropagationCertifier(loop, None).rise(Threat("linf", 0.1, 4), 1)
    assert CERTIFIERS["propagation_one_step"].one_step and CERTIFIERS["propagation_one_step"].incurred


@pytest.fixture
def short_profile(monkeypatch: pytest.MonkeyPatch) -> int:
    """Ball-Circle with a certificate horizon of 2, so that the answer's bisections are quick."""
    get_spec, T = envs.get_spec, 2

    def patched(env: str) -> envs.EnvSpec:
        spec = get_spec(env)
        return dataclasses.replace(spec, profile=dataclasses.replace(spec.profile, certificate_horizon=T))

    monkeypatch.setattr(envs, "get_spec", patched)
    return T


@pytest.mark.slow
def test_the_answer_is_a_certified_eps_below_the_eps_the_attack_needs(short_profile: int) -> None:
    r = analysis.bound_report("ball_circle", (0.001,), (2,), episodes=2, upper_bound="product",
                              config=CertificateConfig(threads=1))
    a, T = r["answer"], short_profile
    loop = ClosedLoop.from_models(*analysis._load("ball_circle", None))
    s0 = analysis.initial_states("ball_circle", range(2))
    assert a["horizon"] == T
    assert a["target"] == pytest.approx(0.1 * float(loop.trivial_cap(s0, T).mean()))
    assert float(certify_loop(loop, s0, a["eps_certified"], T, CONFIG, attack=False).certified.max()) <= a["target"]
    if a["eps_found"] is None:  # two steps of the ball cannot reach 10 % of the cap: the attack says so
        assert "no attack reached C up to ε = 10" in a["sentence"]
        assert float(found_rise(loop, s0, 10.0, T).max()) < a["target"]
    else:
        assert 0 < a["eps_certified"] <= a["eps_found"]
        assert float(found_rise(loop, s0, a["eps_found"], T).max()) >= a["target"]
    assert a["eps_certified_by"] == "propagation" and f"{a['eps_certified']:.3g}" in a["sentence"]
    one = [c for c in r["certificates"] if c["method"] == "propagation_one_step"]
    assert len(one) == 1 and one[0]["held_model"] and one[0]["held_per_state"] and one[0]["states"] == ONE_STEP_STATES
    lemma2 = next(c for c in r["certificates"] if c["method"] == "lemma2_sound_incurred")
    assert one[0]["certified_rise"] < lemma2["certified_rise"]  # far tighter than the Lipschitz form


@pytest.mark.slow
def test_bound_text_ends_with_the_answer(short_profile: int) -> None:
    args = ["bound", "--env", "ball_circle", "--episodes", "2", "--eps", "0.001", "--horizon", "2",
            "--upper-bound", "product"]
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 0, result.output
    last = result.stdout.strip().splitlines()[-1]
    assert last.startswith(f"At T = {short_profile}, ε ≤ ") and ("reaches C from ε ≈" in last
                                                                  or "no attack reached C" in last)
    r = json.loads(CliRunner().invoke(cli, [*args, "--json"]).stdout)
    assert r["answer"]["sentence"] == last
    quiet = CliRunner().invoke(cli, [*args, "--no-answer"])
    assert quiet.exit_code == 0 and not quiet.stdout.strip().splitlines()[-1].startswith("At T =")
