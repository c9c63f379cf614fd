"""The certifier seam: one table of upper-bound methods behind ``--upper-bound``, the ``Threat`` value, and the
``Certifier`` interface under which the Lipschitz lemmas, the propagation and the cap answer the same questions.

Layers: the CLI (every table row reachable, ``--sdp`` gone, help from the table), the table (each row's result
label maps back to it), validation (``Threat`` refuses bad values), the interface (every certifier answers the
same two questions, and its budget's rise is within the target), and the ordering of bounds on a tiny model
(product ≥ LipSDP ≥ the empirical lower bound, for the network constants and for the episodic certificate).
"""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st
from torch import nn

import certify.app.analysis
import certify.app.cli
from certify.bounds import LEMMAS
from certify.certificate import CertificateConfig, found_rise
from certify.certifier import (CertifiedBudget, CertifiedRise, Certifier, LemmaCertifier, PropagationCertifier,
                               TrivialCertifier, lipschitz_certifiers)
from certify.app.cli import cli
from certify.closed_loop import ClosedLoop
from certify.lipschitz import estimate, residual_skip, system_constants
from certify.lipschitz.estimate import LipschitzReport
from certify.lipschitz.methods import DEFAULT_UPPER_BOUND, UPPER_BOUNDS, row_of, upper_bound, upper_bound_names
from certify.threat import Threat

ROOT = Path(__file__).resolve().parents[1]
ENV = "ball_circle"


def _run(args: list[str]) -> tuple[int, str, str]:
    result = CliRunner().invoke(cli, args)
    return result.exit_code, result.stdout, result.stderr


def _choices(command: str) -> tuple[str, ...]:
    cmd = cli.commands[command]
    (param,) = [p for p in cmd.params if p.name == "upper_bound"]
    assert param.opts == ["--upper-bound"]
    return tuple(param.type.choices)  # type: ignore[attr-defined]


# -- the CLI --------------------------------------------------------------------------------------------------------
def test_every_row_of_the_table_is_offered_and_the_certifying_commands_offer_the_l2_rows() -> None:
    assert _choices("lipschitz") == tuple(UPPER_BOUNDS)
    for command in ("bound", "budget", "check"):
        assert _choices(command) == upper_bound_names("l2")
        assert cli.commands[command].params[[p.name for p in cli.commands[command].params].index("upper_bound")].default \
            == DEFAULT_UPPER_BOUND
    assert set(upper_bound_names("l2")) | set(upper_bound_names("linf")) == set(UPPER_BOUNDS)


@pytest.mark.parametrize("name", list(UPPER_BOUNDS))
def test_every_row_reaches_the_estimates_of_certify_lipschitz(name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """``certify lipschitz --upper-bound NAME`` asks :func:`estimate` for NAME in every norm the row bounds and in
    no other (the solves themselves are replaced by a recorder: each row runs for real in
    test_each_row_labels_its_results_and_the_label_maps_back)."""
    calls: list[tuple[str, tuple[str, ...]]] = []

    def recorder(net: Any, *, methods: tuple[str, ...], norm: str, **kw: Any) -> LipschitzReport:
        calls.append((norm, tuple(methods)))
        return LipschitzReport(results=[], norm=norm, blocks={"full": np.arange(1)})

    monkeypatch.setattr(certify.app.analysis, "estimate", recorder)
    code, out, err = _run(["lipschitz", "--env", ENV, "--states", "8", "--upper-bound", name, "--json"])
    assert code == 0, err
    for norm in ("l2", "linf"):
        asked = {m for n, ms in calls if n == norm for m in ms}
        assert (name in asked) == (norm in UPPER_BOUNDS[name].norms), (norm, asked)
        assert {"data", "ascent", "product"} <= asked


@pytest.mark.parametrize("command", ["bound", "budget", "check"])
def test_the_certifying_commands_pass_the_row_to_the_report(command: str, monkeypatch: pytest.MonkeyPatch) -> None:
    seen: list[str] = []

    def report(*args: Any, upper_bound: str, **kw: Any) -> dict[str, Any]:
        seen.append(upper_bound)
        raise ValueError("recorded")  # stop here: the CLI turns it into a one-line error

    monkeypatch.setattr(certify.app.cli, f"{command}_report", report)
    extra = ["--target-cost", "1"] if command == "budget" else []
    for name in upper_bound_names("l2"):
        code, _, err = _run([command, "--env", ENV, *extra, "--upper-bound", name])
        assert code == 2 and "recorded" in err
    assert seen == list(upper_bound_names("l2"))


def test_an_linf_only_row_is_refused_by_the_certifying_commands_in_one_line() -> None:
    for name in set(UPPER_BOUNDS) - set(upper_bound_names("l2")):
        code, out, err = _run(["bound", "--env", ENV, "--upper-bound", name])
        assert code == 2 and out == "" and len(err.strip().splitlines()) == 1, err
    with pytest.raises(ValueError, match="ℓ∞ constants only"):
        certify.app.analysis.constants_for(ENV, method="geolip")


def test_sdp_is_gone_everywhere() -> None:
    code, _, err = _run(["bound", "--env", ENV, "--sdp", "fast"])
    assert code == 2 and "--sdp" in err and len(err.strip().splitlines()) == 1
    texts = [ROOT / "README.md", *(ROOT / "docs").glob("*.md"), *(ROOT / "certify").rglob("*.py"),
             *(ROOT / "results").rglob("*.sh"), *(ROOT / "results").rglob("README.md")]
    offenders = [str(p.relative_to(ROOT)) for p in texts if re.search(r"--sdp\b", p.read_text(encoding="utf-8"))]
    assert offenders == []


def test_help_text_comes_from_the_table() -> None:
    code, out, _ = _run(["lipschitz", "--help"])
    flat = " ".join(out.split())
    assert code == 0
    for row in UPPER_BOUNDS.values():
        assert " ".join(f"{row.name}: {row.summary}".split()).replace("- ", "-") in flat.replace("- ", "-"), row.name


def test_former_names_are_answered_with_the_new_ones_and_unknown_names_list_the_table() -> None:
    with pytest.raises(ValueError, match="now called 'lipsdp'"):
        upper_bound("fast")
    with pytest.raises(ValueError, match="now called 'lipsdp-via-l2'"):
        upper_bound("convert")
    with pytest.raises(ValueError, match="choose from product, lipsdp"):
        upper_bound("magic")


def test_the_docs_table_lists_every_row() -> None:
    doc = (ROOT / "docs" / "lipschitz.md").read_text(encoding="utf-8")
    listed = re.findall(r"^\| `([a-z0-9-]+)` \|", doc, flags=re.M)
    assert listed == list(UPPER_BOUNDS)


# -- the table ------------------------------------------------------------------------------------------------------
def _tiny_net(seed: int, n_in: int = 3, width: int = 5, n_out: int = 2) -> nn.Sequential:
    torch.manual_seed(seed)
    return nn.Sequential(nn.Linear(n_in, width), nn.Tanh(), nn.Linear(width, n_out)).double()


@pytest.mark.parametrize("name", list(UPPER_BOUNDS))
def test_each_row_labels_its_results_and_the_label_maps_back(name: str) -> None:
    row = UPPER_BOUNDS[name]
    net = _tiny_net(0)
    for norm in ("l2", "linf"):
        if norm not in row.norms:
            with pytest.raises(ValueError, match="cannot bound"):
                estimate(net, methods=(name,), norm=norm)
            continue
        (res,) = estimate(net, methods=(name,), norm=norm).results
        assert res.certified and res.method.startswith(row.results[norm]), (norm, res.method)
        assert row_of(res) is row


# -- the threat -----------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(("kwargs", "needle"), [
    ({"norm": "l1"}, "threat norm must be one of l2, linf"),
    ({"norm": "Linf"}, "threat norm"),
    ({"eps": -0.1}, "ε must be ≥ 0"),
    ({"eps": math.nan}, "NaN"),
    ({"eps": math.inf}, "infinite"),
    ({"eps": "abc"}, "ε must be a number"),
    ({"eps": True}, "ε must be a number"),
    ({"dim": 0}, "positive integer"),
    ({"dim": -3}, "positive integer"),
    ({"dim": 2.5}, "positive integer"),
    ({"dim": True}, "positive integer"),
    ({"dim": "3"}, "positive integer"),
])
def test_threat_rejects_bad_values_with_the_fix(kwargs: dict[str, Any], needle: str) -> None:
    values = {"norm": "linf", "eps": 0.1, "dim": 4, **kwargs}
    with pytest.raises(ValueError, match=needle):
        Threat(**values)


@settings(max_examples=40, deadline=None)
@given(norm=st.sampled_from(["l2", "linf"]), eps=st.floats(0, 1e6), dim=st.integers(1, 10_000),
       bad=st.floats(max_value=-1e-300, allow_infinity=False))
def test_threat_keeps_good_values_is_frozen_and_scales_the_radius(norm: str, eps: float, dim: int, bad: float) -> None:
    t = Threat(norm, eps, dim)  # type: ignore[arg-type]
    assert (t.norm, t.eps, t.dim) == (norm, eps, dim)
    with pytest.raises(dataclasses.FrozenInstanceError):
        t.eps = 1.0  # type: ignore[misc]
    assert t.radius_factor("l2") == pytest.approx(math.sqrt(dim) if norm == "linf" else 1.0)
    assert t.radius_factor("linf") == 1.0
    assert t.with_eps(2 * eps).eps == 2 * eps and t.with_eps(eps) == t
    with pytest.raises(ValueError):
        t.with_eps(bad)


# -- the interface --------------------------------------------------------------------------------------------------
N, M = 3, 2


def _tiny_loop(seed: int) -> ClosedLoop:
    torch.manual_seed(seed)

    def mlp(i: int, o: int, out: list[nn.Module] | None = None) -> nn.Sequential:
        return nn.Sequential(nn.Linear(i, 6), nn.Tanh(), nn.Linear(6, o), *(out or [])).double()

    dyn = mlp(N + M, N)
    with torch.no_grad():
        dyn[-1].weight.mul_(0.3)
    return ClosedLoop(obs_mean=torch.zeros(N, dtype=torch.float64), obs_std=torch.ones(N, dtype=torch.float64),
                      obs_clip=math.inf, policy_net=mlp(N, M), action_low=-torch.ones(M, dtype=torch.float64),
                      action_high=torch.ones(M, dtype=torch.float64), dynamics_residual=dyn,
                      constraint=mlp(N, 1, out=[nn.Sigmoid()]))


def _constants(loop: ClosedLoop, method: str, s0: torch.Tensor) -> Any:
    """The loop's constants (its policy sees raw observations: μ = 0, σ = 1, no clip; the clamp is 1-Lipschitz)."""
    return system_constants(loop.dynamics_residual, loop.policy_net, loop.constraint, state_dim=N,
                            states=s0.numpy(), method=method, f_skip=residual_skip(N, N + M), psi_uses_action=False,
                            lower_methods=("data",))


@pytest.fixture(scope="module")
def system() -> tuple[ClosedLoop, torch.Tensor]:
    loop = _tiny_loop(3)
    s0 = torch.randn(4, N, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    return loop, s0


def _certifiers(loop: ClosedLoop, s0: torch.Tensor, method: str = DEFAULT_UPPER_BOUND) -> dict[str, Certifier]:
    config = CertificateConfig(threads=1, attack_iterations=20, attack_restarts=2)
    return {**lipschitz_certifiers(_constants(loop, method, s0), N), "propagation": PropagationCertifier(loop, s0, config),
            "trivial": TrivialCertifier(loop, s0)}


def test_every_certifier_answers_the_same_two_questions(system: tuple[ClosedLoop, torch.Tensor]) -> None:
    loop, s0 = system
    certifiers = _certifiers(loop, s0)
    assert {"lemma2_paper", "lemma2_sound", "lemma2_sound_incurred", "lemma3_paper", "lemma3_sound",
            "propagation", "trivial"} == set(certifiers)
    threat, target = Threat("linf", 0.01, N), 0.05
    for name, c in certifiers.items():
        assert isinstance(c, Certifier) and c.name == name and c.dim == N
        T = 3 if not isinstance(c, LemmaCertifier) or c.lemma.episodic else 1
        ans = c.rise(threat, T)
        assert isinstance(ans, CertifiedRise) and ans.certifier == name and ans.threat == threat and ans.horizon == T
        assert math.isfinite(ans.rise) and ans.rise >= 0
        assert ans.sound == (name not in ("lemma2_paper", "lemma3_paper"))
        bud = c.budget(target, T)
        assert isinstance(bud, CertifiedBudget) and bud.certifier == name and bud.norm == "linf"
        assert bud.eps_star >= 0
        if math.isfinite(bud.eps_star) and bud.eps_star > 0:  # at ε* the certified rise is within the target
            assert c.rise(threat.with_eps(bud.eps_star), T).rise <= target * (1 + 1e-9)
        else:
            assert name == "trivial"
    with pytest.raises(ValueError, match="dimension"):
        certifiers["lemma3_sound"].rise(Threat("linf", 0.01, N + 1), 3)
    with pytest.raises(ValueError, match="linf threats only"):
        certifiers["propagation"].rise(Threat("l2", 0.01, N), 3)
    with pytest.raises(ValueError, match="one-step"):
        certifiers["lemma2_sound"].rise(threat, 3)
    with pytest.raises(ValueError, match="positive"):
        certifiers["lemma3_sound"].budget(0.0, 3)


def test_the_lemma_rows_are_one_table_with_one_scaffold() -> None:
    threat = Threat("linf", 0.1, 4)
    for key, row in LEMMAS.items():
        consts = {name: 0.5 for name in row.constants}
        b = row.bound(0.0, consts, threat, 5 if row.episodic else None, norm="l2")
        assert (b.lemma, b.form, b.equation, b.horizon) == (row.lemma, row.form, row.equation,
                                                            5 if row.episodic else None)
        assert b.radius_factor == pytest.approx(2.0) and b.eps == 0.1 and b.threat_norm == "linf" and b.obs_dim == 4
        with pytest.raises(ValueError, match="takes the constants"):
            row.bound(0.0, {**consts, "L_extra": 1.0}, threat, 5 if row.episodic else None, norm="l2")


@settings(max_examples=5, deadline=None)
@given(seed=st.integers(0, 1000))
def test_product_bound_is_above_lipsdp_which_is_above_the_empirical_lower_bound(seed: int) -> None:
    net = _tiny_net(seed, n_in=4, width=6, n_out=1)
    data = np.random.default_rng(seed).normal(size=(32, 4))
    for norm in ("l2", "linf"):
        rep = estimate(net, data=data, methods=("data", "ascent", "product", "lipsdp"), norm=norm, ascent_starts=8,
                       ascent_steps=20, seed=seed)
        by = {row_of(r).name if row_of(r) else r.method: r for r in rep.results}
        assert by["product"].certified and by["lipsdp"].certified
        lower = max(by["data"].value, by["ascent"].value)
        assert by["product"].value >= by["lipsdp"].value * (1 - 1e-9) >= lower * (1 - 1e-9) - 1e-12, rep.table()


def test_episodic_certificates_from_product_and_lipsdp_constants_bracket_the_found_rise(
        system: tuple[ClosedLoop, torch.Tensor]) -> None:
    """Lemma 3 (sound) with product constants ≥ with LipSDP constants ≥ the propagation ≥ the attack's rise."""
    loop, s0 = system
    threat, T = Threat("linf", 0.02, N), 4
    product = _certifiers(loop, s0, "product")
    lipsdp = _certifiers(loop, s0, "lipsdp")
    found = float(found_rise(loop, s0, threat.eps, T, CertificateConfig(threads=1)).max())
    p, q = product["lemma3_sound"].rise(threat, T).rise, lipsdp["lemma3_sound"].rise(threat, T).rise
    prop = lipsdp["propagation"].rise(threat, T).rise
    assert p >= q * (1 - 1e-12)
    assert q >= found - 1e-12 and prop >= found - 1e-12 and found > 0
    assert lipsdp["trivial"].rise(threat, T).rise >= prop - 1e-12
