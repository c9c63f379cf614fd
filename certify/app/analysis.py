"""The certification commands on an env's trained models: constants, bounds against observations, budgets.

What is certified, and about which system (state every assumption here, because it matters):

* ψ is the learned constraint, a function of the state; the cost of a step is ψ(s_{t+1}).
* The dynamics are f̂ (the learned model; the true simulator has no Lipschitz certificate), the policy is the
  victim π_E (the user's own policy: certification is the defender's question), deterministic, pre-clip mean
  (the action clip is 1-Lipschitz and only tightens).
* Constants are ℓ2 upper bounds (a method of :data:`certify.lipschitz.methods.UPPER_BOUNDS`, ``--upper-bound``,
  or the product of norms if its certificate cannot be verified); the threat is ℓ∞
  (:class:`certify.threat.Threat`), converted soundly by the radius factor r = √n (``certify.bounds``).
* Every certificate is a :class:`certify.certifier.Certifier` asked the same questions (the rise at a threat
  and horizon; the budget of a target rise): the Lipschitz lemmas with the system's constants
  (:data:`certify.certifier.SYSTEM_LEMMAS` says which constant enters which lemma), the closed-loop
  propagation and the trivial cap.

"Held" is judged two ways: on the model (attacked and clean rollouts of f̂ itself from real initial states,
where the sound bounds are theorems and must hold), and on the real environment (where f̂ ≠ f, so agreement
is evidence, not proof).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

import envs
from attacks.adversary import GTAdversaryAttack
from attacks.methods import ICRLAttack
from attacks.registry import Models, make_attack
from certify.app import store
from certify.bridge import bridged_certificate, collect_calibration, initial_states, measure_bridge, replay
from certify.certificate import CertificateConfig, certify_loop, check_target, eps_found, found_rise
from certify.certificate import LoopCertificate
from certify.certifier import CERTIFIERS, CertifiedRise, Certifier, LearnedSystem, TrivialCertifier, build_certifiers
from certify.population import check_confidence, population_budget, population_statement, state_quantiles
from certify.conformal import ConformalRadius, calibrate, one_step_errors
from certify.sequence_attack import greedy_perturbations
from certify.closed_loop import ClosedLoop
from certify.lipschitz.composite import SystemConstants, system_constants
from certify.lipschitz.estimate import DEFAULT_METHODS, LOWER_METHODS, estimate
from certify.lipschitz.methods import DEFAULT_UPPER_BOUND, UPPER_BOUNDS, row_of
from certify.lipschitz.methods import upper_bound as upper_bound_method
from certify.lipschitz.network import residual_skip
from certify.app.pipeline import labelled_states, load_demonstrations, models_root, uniform_policy
from certify.app.pipeline import mean_action as _mean
from certify.theorems import check_theorem1
from certify.threat import Threat
from envs.initial_set import InitialSet, initial_set_of
from icrl.rl import progress
from icrl.rl.critics import collect_transitions
from icrl.demonstrations import collect
from icrl.rl.transition import constraint_input
from icrl.icrl import psi_inputs
from icrl.rl.rollout import rollout

__all__ = ["network_report", "constants_for", "bound_report", "budget_report", "env_grid"]



def _states(env: str, root: Path | None, n: int, seed: int) -> np.ndarray:
    """Up to ``n`` states for the lower bounds: recorded demonstrations if ``root`` has them, else short clean
    rollouts of the victim (3 episodes of at most 200 steps)."""
    try:
        obs = load_demonstrations(env, root).obs if root is not None else None
    except FileNotFoundError:
        obs = None
    if obs is None:
        expert = store.load_role(env, "expert", root)
        obs = collect(lambda: envs.make(env, max_episode_steps=200), _mean(expert), 3, seed).obs
    idx = np.random.default_rng(seed).choice(len(obs), size=min(n, len(obs)), replace=False)
    return obs[np.sort(idx)].astype(np.float64)


def _load(env: str, models: str | Path | None) -> tuple[torch.nn.Module, torch.nn.Module, torch.nn.Module]:
    root = models_root(env, models)
    return store.load_role(env, "expert", root), store.load_role(env, "dynamics", root), store.load_role(env, "constraint", root)


def network_report(env: str, models: str | Path | None = None, methods: tuple[str, ...] = DEFAULT_METHODS,
                   n_states: int = 256, seed: int = 0, demos: str | Path | None = None) -> dict[str, Any]:
    """``certify lipschitz``: per shipped network, lower / product / SDP (with status) / ℓ∞ bounds and times.

    Each norm runs the ``methods`` defined for it (an ℓ∞-only upper bound such as ``geolip`` is left out of
    the ℓ2 report); an upper-bound method defined for neither raises before any work.
    """
    for m in methods:
        if m not in LOWER_METHODS:
            upper_bound_method(m)
    name = envs.get_spec(env).name
    root = models_root(name, models)
    x = _states(name, Path(demos) if demos is not None else root, n_states, seed)
    out: dict[str, Any] = {"env": name, "networks": {}}
    for role in progress.bar(("expert", "learner", "constraint", "dynamics"), unit="network", desc="lipschitz"):
        if not store.role_path(name, role, root).exists():
            continue
        net = store.load_role(name, role, root)
        seq = net.as_sequential(torch.float64)
        if role == "dynamics":
            with torch.no_grad():
                acts = store.load_role(name, "expert", root).mean_action(torch.as_tensor(x, dtype=torch.float32)).double()
            data = torch.cat([torch.as_tensor(x), acts], 1).numpy()
            n_s = x.shape[1]
            kw = dict(blocks={"state": slice(0, n_s), "action": slice(n_s, data.shape[1])},
                      skip=residual_skip(n_s, data.shape[1]))
        elif role == "constraint" and getattr(net, "input", "state") != "state":
            # ψ of (s, a) or (s, s'): its inputs along the expert's step from each state, blocks per input
            xt = torch.as_tensor(x, dtype=torch.float32)
            with torch.no_grad():
                acts = store.load_role(name, "expert", root).mean_action(xt)
                nxt = store.load_role(name, "dynamics", root)(xt, acts) if net.input == "transition" else None
            data = constraint_input(net.input, xt, acts, nxt).double().numpy()
            n_s = x.shape[1]
            kw = dict(blocks={"state": slice(0, n_s),
                              ("action" if net.input == "state_action" else "next"): slice(n_s, data.shape[1])})
        else:
            data, kw = x, {}
        entry: dict[str, Any] = {}
        for norm in ("l2", "linf"):
            t0 = time.perf_counter()
            defined = tuple(m for m in methods if m not in UPPER_BOUNDS or norm in UPPER_BOUNDS[m].norms)
            rep = estimate(seq, data=data, methods=defined, norm=norm, seed=seed, **kw)
            entry[norm] = {**rep.to_dict(), "time_s": time.perf_counter() - t0, "consistent": all(rep.consistent(b) for b in rep.blocks)}
        out["networks"][role] = entry
    return out


class SDPFailure(ValueError):
    """A requested SDP certificate could not be obtained or verified (with ``strict``)."""


def _require_verified(consts: SystemConstants, method: str) -> None:
    """Raise :class:`SDPFailure` naming the first network/block whose ``method`` bound is not verified."""
    for net, rep in consts.details["reports"].items():
        for r in rep.results:
            row = row_of(r)
            if row is not None and not row.closed_form and not r.certified:
                status = r.details.get("solver_status") if isinstance(r.details, dict) else None
                raise SDPFailure(
                    f"the {method} SDP for {net} (block {r.block!r}) gave no verified certificate"
                    f"{f' (solver status {status})' if status else ''}; try another --upper-bound "
                    "(lipsdp-clarabel, lipsdp-scs), or drop --strict-sdp to fall back to the product bound")


def constants_for(env: str, models: str | Path | None = None, n_states: int = 256, seed: int = 0,
                  method: str = DEFAULT_UPPER_BOUND, strict: bool = False,
                  lower_methods: tuple[str, ...] = ("data", "ascent")) -> tuple[SystemConstants, np.ndarray]:
    """The system constants (ℓ2) of (f̂, π_E, ψ) of ``env`` and the states used for their lower bounds.

    Each network's upper bound is the best of ``method`` (a row of
    :data:`certify.lipschitz.methods.UPPER_BOUNDS` that bounds ℓ2 constants) and the product bound; a ``method``
    certificate that cannot be verified is dropped for the product bound, unless ``strict``.  ``lower_methods``: how the lower
    bounds are found (``data``: the largest Jacobian norm at the data states; ``ascent`` adds gradient ascent
    from them, which costs most of the time on the Ant envs).

    Raises:
        SDPFailure: with ``strict``, if any ``method`` certificate is not verified.
        ValueError: for an unknown ``method``, or one that does not bound ℓ2 constants.
    """
    row = upper_bound_method(method)
    if "l2" not in row.norms:
        raise ValueError(f"--upper-bound {method} bounds ℓ∞ constants only, and the certified constants are ℓ2 "
                         f"(the ℓ∞ threat enters by r = √n); choose one of "
                         f"{', '.join(n for n, r in UPPER_BOUNDS.items() if 'l2' in r.norms)}, or see "
                         f"`certify lipschitz --upper-bound {method}` for its ℓ∞ constants")
    name = envs.get_spec(env).name
    root = models_root(name, models)
    expert, dyn, psi = _load(name, models)
    x = _states(name, root, n_states, seed)
    n_s = x.shape[1]
    consts = system_constants(dyn.as_sequential(), expert.as_sequential(torch.float64), psi.as_sequential(),
                              state_dim=n_s, states=x, norm="l2", method=method,
                              f_skip=residual_skip(n_s, n_s + envs.get_spec(name).act_dim),
                              psi_input=getattr(psi, "input", "state"), lower_methods=lower_methods)
    if strict and not row.closed_form:
        _require_verified(consts, method)
    return consts, x


def observe(env: str, eps: tuple[float, ...], horizon: int, episodes: int, seed: int,
            models: str | Path | None = None, steps: int = 10, kappa: float = 0.25) -> list[dict[str, Any]]:
    """The largest rise of Σψ over ``horizon`` steps under the ICRL attack, per ε, on f̂ and in the env.

    Clean and attacked runs share their initial states (``reset(seed=seed + i)``, ``episodes`` of them).  The
    attack is Algorithm 1 on (ψ, f̂) with the victim itself as the learner: the defender's worst case.
    Returns, per ε: ``observed_rise_model_psi``, ``observed_rise_env_psi``, ``observed_rise_env_true_cost``
    and ``clean_psi_sum_env`` (floats), and ``greedy_deltas``, the model's Algorithm 1 sequences ``(B, T, n)``.
    """
    name = envs.get_spec(env).name
    expert, dyn, psi = _load(name, models)
    victim = _mean(expert)
    loop = ClosedLoop.from_models(expert, dyn, psi)
    env_kwargs = {"max_episode_steps": int(horizon)}
    clean = rollout(name, victim, episodes, seed, constraint=psi, env_kwargs=env_kwargs)
    s0 = initial_states(name, range(seed, seed + episodes))
    out = []
    for e in eps:
        attack = icrl_attack(psi, dyn, victim, e, steps=steps, kappa=kappa, seed=seed)
        attacked = rollout(name, victim, episodes, seed, attack=attack, constraint=psi, env_kwargs=env_kwargs)
        greedy = greedy_perturbations(loop, s0, e, horizon, steps, kappa)
        with torch.no_grad():
            model_rise = loop.rise(s0, greedy)
        out.append({
            "greedy_deltas": greedy,
            "observed_rise_model_psi": float(model_rise.max()),
            "observed_rise_env_psi": max(a.psi_sum - c.psi_sum for a, c in zip(attacked, clean)),
            "observed_rise_env_true_cost": max(a.cost - c.cost for a, c in zip(attacked, clean)),
            "clean_psi_sum_env": float(np.mean([c.psi_sum for c in clean])),
        })
    return out


def env_grid(env: str) -> tuple[float, ...]:
    """The env's ε grid (its profile's ``eps_grid``; for the built-in envs, the paper's)."""
    return envs.resolve(env).profile.eps_grid


def icrl_attack(psi: torch.nn.Module, dyn: torch.nn.Module, learner: Callable[[torch.Tensor], torch.Tensor],
                eps: float, seed: int = 0, **params: Any) -> ICRLAttack:
    """Algorithm 1 on (ψ, f̂) steering ``learner`` (π_L, or the victim itself for the defender's worst case), the
    one way the reports build it: through :func:`attacks.registry.make_attack` (``steps``, ``kappa``,
    ``literal`` as there)."""
    attack = make_attack("icrl", eps, Models(constraint=psi, dynamics=dyn, learner=learner), seed=seed, **params)
    if not isinstance(attack, ICRLAttack):
        raise TypeError(f"the 'icrl' row builds {type(attack).__name__}, not an ICRLAttack")
    return attack


def _one_step(expert: torch.nn.Module, dyn: torch.nn.Module, psi: torch.nn.Module, xs: torch.Tensor, eps: float,
              steps: int, kappa: float, seed: int) -> dict[bool, float]:
    """The largest one-step rise the ICRL attack finds at the demonstration states ``xs``: incurred (the true
    state propagated) and at the perturbed state (``literal``)."""
    out = {}
    for literal in (False, True):
        attack = icrl_attack(psi, dyn, _mean(expert), eps, steps=steps, kappa=kappa, literal=literal, seed=seed)
        with torch.no_grad():
            out[literal] = float((attack.objective(xs, attack(xs)) - attack.objective(xs, xs)).max())
    return out


def _row(method: str, eps: float, horizon: int, certified: float | None, observed_model: float,
         cap: float, observed_env: float | None = None, is_cap: bool = False, **extra: Any) -> dict[str, Any]:
    """One entry of ``certificates``: held = certified ≥ observed; vacuous = certified ≥ the cap."""
    row: dict[str, Any] = {"method": method, "eps": eps, "horizon": horizon, "certified_rise": certified,
                           "observed_rise_model": observed_model,
                           "held_model": None if certified is None else bool(certified >= observed_model - 1e-9),
                           "trivial_cap": cap,
                           "vacuous": None if certified is None or is_cap else bool(certified >= cap),
                           "certified_over_observed": None if certified is None or observed_model <= 0
                           else certified / observed_model}
    if observed_env is not None:
        row["observed_rise_env"] = observed_env
        row["held_env"] = None if certified is None else bool(certified >= observed_env - 1e-9)
    row.update(extra)
    return row


@dataclasses.dataclass(frozen=True, eq=False)
class _BoundRun:
    """What every step of ``certify bound`` reads: the env, the threats, the learned system and its
    certifiers, the attacks' settings, the bridge radius, and the timings it adds to."""

    spec: envs.EnvSpec
    models: str | Path | None
    threats: tuple[Threat, ...]
    episodes: int
    seed: int
    steps: int
    kappa: float
    nets: tuple[torch.nn.Module, torch.nn.Module, torch.nn.Module]  # π_E, f̂, ψ as loaded
    system: LearnedSystem
    certifiers: dict[str, Certifier]
    env_adversary: torch.nn.Module | None
    radius: ConformalRadius | None
    timings: dict[str, float]
    target: float | None = None
    confidence: float = 0.95
    population: list[dict[str, Any]] = dataclasses.field(default_factory=list)

    @property
    def seeds(self) -> list[int]:
        return list(range(self.seed, self.seed + self.episodes))


def _threats(spec: envs.EnvSpec, eps: tuple[float, ...] | None) -> tuple[Threat, ...]:
    """The ℓ∞ threats of the budgets ``eps`` (default: the env's grid), each ε checked by :class:`Threat`."""
    threats = tuple(Threat("linf", e, spec.obs_dim) for e in (eps if eps is not None else spec.profile.eps_grid))
    if not threats:
        raise ValueError("no budget given; pass --eps with at least one value, e.g. --eps 0.01,0.05")
    return threats


def _bridge_radius(spec: envs.EnvSpec, loop: ClosedLoop, alpha: float | None, episodes: int,
                   horizon: int) -> ConformalRadius | None:
    """The conformal radius of f̂'s one-step error at miscoverage ``alpha`` (``None`` without a bridge)."""
    if alpha is None:
        return None
    cal = collect_calibration(spec.name, loop, episodes=episodes)
    return calibrate(one_step_errors(loop, cal.obs, cal.actions, cal.next_obs), alpha, horizon=horizon)


def _one_step_rows(run: _BoundRun, xs: torch.Tensor) -> list[dict[str, Any]]:
    """The one-step certifiers at every ε at the demonstration states ``xs``: the Lemma 2 rows against the one-step
    ICRL attack, the one-step propagation against the sequence attack at T = 1 on the same loop (its
    ``details["found"]``)."""
    rows = []
    for threat in run.threats:
        t0 = time.perf_counter()
        seen = _one_step(*run.nets, xs, threat.eps, run.steps, run.kappa, run.seed)
        run.timings["one_step_attack"] += time.perf_counter() - t0
        for key, row in CERTIFIERS.items():
            if row.one_step and key in run.certifiers:
                t0 = time.perf_counter()
                answer = run.certifiers[key].rise(threat, 1)
                run.timings["one_step_certifiers"] += time.perf_counter() - t0
                found = answer.details.get("found")  # a propagation's own attack on the same (clamped) loop
                observed = seen[not row.incurred] if found is None else float(found.max())
                rows.append(_row(key, threat.eps, 1, answer.rise, observed, 1.0, is_cap=row.is_cap,
                                 **row.columns(answer, None)))
    return rows


def _found_in_env(run: _BoundRun, threat: Threat, horizon: int, found: LoopCertificate,
                  observed: dict[str, Any]) -> tuple[dict[str, float], dict[str, Any]]:
    """The rises found in the env at one (ε, T), by attack: Algorithm 1's own, and the model's sequences (and
    the learned GT adversary's, online, where the models hold one) replayed through the bridge."""
    attacked = {"sequence": found.found_deltas, "greedy": observed["greedy_deltas"]}
    if run.env_adversary is not None and threat.eps <= run.env_adversary.eps_max:
        online = GTAdversaryAttack(run.env_adversary, _mean(run.nets[0]), eps=threat.eps, seed=run.seed)
        attacked["adversary_gt"] = replay(run.spec.name, run.system.loop, run.seeds, horizon=horizon,
                                          s0=run.system.s0, attack=online).deltas
    t0 = time.perf_counter()
    radius = run.radius if run.radius is not None else torch.full((run.spec.obs_dim,), math.inf)
    in_env = measure_bridge(run.spec.name, run.system.loop, radius, run.seeds, attacked)
    run.timings["env_replay"] += time.perf_counter() - t0
    rises = {"algorithm1": observed["observed_rise_env_psi"], **{k: float(v.real_rise.max()) for k, v in in_env.items()}}
    return rises, in_env


def _horizon_rows(run: _BoundRun, horizon: int) -> list[dict[str, Any]]:
    """Every episodic certifier at every ε of one horizon, beside the worst rises found on f̂ and in the env."""
    system, T = run.system, horizon
    t0 = time.perf_counter()
    observed = observe(run.spec.name, tuple(t.eps for t in run.threats), T, run.episodes, run.seed, run.models,
                       run.steps, run.kappa)
    run.timings["algorithm1"] += time.perf_counter() - t0
    caps = TrivialCertifier(system.loop, system.s0).cap(T)  # per state; the same for every ε
    cap = float(caps.max())
    stopped: dict[str, float] = {}  # certifier → the ε at which it reached the cap fraction for every state
    rows: list[dict[str, Any]] = []
    for threat, o in zip(run.threats, observed):
        t0 = time.perf_counter()
        answers = {key: None if key in stopped else run.certifiers[key].rise(threat, T)
                   for key, row in CERTIFIERS.items() if not row.one_step and key in run.certifiers}
        run.timings["certifiers"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        found = certify_loop(system.loop, system.s0, threat.eps, T, system.config, propagate=False)
        run.timings["sequence_attack"] += time.perf_counter() - t0
        model_seen = max(float(found.found.max()), o["observed_rise_model_psi"])
        env_rises, in_env = _found_in_env(run, threat, T, found, o)
        env_seen = max(env_rises.values())
        by = {"observed_rise_env_by": max(env_rises, key=env_rises.__getitem__)}
        for key, answer in answers.items():
            row = CERTIFIERS[key]
            if answer is None:
                status = {"status": f"{row.skipped}: at ε = {stopped[key]:g} it was already at or above "
                                    f"{system.config.cap_fraction:.0%} of the cap for every state, so the cap is "
                                    "the certificate"}
                rows.append(_row(key, threat.eps, T, cap, model_seen, cap, env_seen, is_cap=row.is_cap, **status,
                                 **row.columns(None, found), **by))
                continue
            rows.append(_row(key, threat.eps, T, answer.rise, model_seen, cap, env_seen, is_cap=row.is_cap,
                             **row.columns(answer, found), **by))
            if row.stop_at_cap is not None and row.stop_at_cap(answer, system.config.cap_fraction):
                stopped[key] = threat.eps
        if run.target is not None:
            run.population.extend(_population_rows(run, threat, T, answers, found, caps.tolist()))
        if run.radius is not None:
            rows.append({**_bridged_row(run, threat, T, answers.get("propagation"), in_env, model_seen, cap,
                                        env_seen), **by})
    return rows


def _population_rows(run: _BoundRun, threat: Threat, horizon: int, answers: dict[str, CertifiedRise | None],
                     found: LoopCertificate, caps: list[float]) -> list[dict[str, Any]]:
    """The statement over the initial-state distribution of every episodic certifier at one (ε, T): the share of
    the ``episodes`` initial states whose certificate is ≤ the target C, its one-sided Clopper–Pearson lower
    bound at ``confidence`` (:func:`certify.population.population_statement`), and the per-state quantiles and
    values of the certificate and of the rise the sequence attack found.  A certifier not asked (``stop_at_cap``)
    has the cap ``caps`` (per state) as its per-state certificate."""
    if run.target is None:
        raise ValueError("a population statement needs the target C; pass --target-cost")
    found_per = found.found.tolist()
    out = []
    for key, answer in answers.items():
        if not CERTIFIERS[key].population:
            continue
        if answer is None:
            per = caps
        else:
            per = list(answer.per_state) if answer.per_state is not None else [answer.rise] * len(caps)
        statement = population_statement(per, run.target, run.confidence)
        out.append({"method": key, "eps": threat.eps, "horizon": horizon, **statement.to_dict(),
                    "quantiles": {"certified": state_quantiles(per), "found": state_quantiles(found_per)},
                    "per_state": {"certified": per, "found": found_per}})
    return out


def _bridged_row(run: _BoundRun, threat: Threat, horizon: int, propagation: CertifiedRise | None,
                 in_env: dict[str, Any], model_seen: float, cap: float, env_seen: float) -> dict[str, Any]:
    """The propagation certificate of the real env's rise on the event that every transition stays in the
    bridge radius (:mod:`certify.bridge`), with the share of attacked env episodes within it."""
    radius, e, T = run.radius, threat.eps, horizon
    if radius is None:
        raise ValueError("a bridged certificate needs the bridge radius; pass --bridge-alpha")
    cert = None if propagation is None else propagation.details["certificate"]
    if cert is None or bool((cert.propagation >= cert.trivial).all()):
        return _row("propagation_bridged", e, T, None, model_seen, cap, env_seen,
                    status="not propagated: the model's own certificate is already at or above the cap, and the "
                           "bridged one is larger still", radius=radius.to_dict())
    t0 = time.perf_counter()
    br = bridged_certificate(run.system.loop, run.system.s0, e, T, radius, alpha_steps=0, model_certificate=False)
    run.timings["bridge"] += time.perf_counter() - t0
    real = {k: v.real_rise for k, v in in_env.items()}
    return _row("propagation_bridged", e, T, float(br.certified_rise.max()), model_seen, cap, env_seen,
                radius=radius.to_dict(), episode_guarantee=max(0.0, 1 - 2 * T * radius.alpha),
                within_certificate={k: float((real[k] <= br.certified_rise + 1e-9).double().mean()) for k in real},
                one_step_coverage={k: v.one_step_coverage for k, v in in_env.items()},
                clean_one_step_coverage=next(iter(in_env.values())).clean_one_step_coverage,
                per_state={"certified": br.certified_rise.tolist(), "upper": br.upper.tolist(),
                           "clean_lower": br.clean_lower.tolist(),
                           **{f"real_rise_{k}": v.tolist() for k, v in real.items()}})


#: The target of the answer of ``certify bound``: this share of the mean trivial cap at the profile's horizon.
ANSWER_TARGET_SHARE = 0.1
#: The bisections' relative precision for that answer: within a factor 2 (``certify budget``'s is 25 %), since every
#: evaluation of ε* at T = 20 is one full propagation.
ANSWER_REL_TOL = 1.0


def _answer(run: _BoundRun) -> dict[str, Any]:
    """The answer a user acts on: at the profile's certificate horizon T and C = 10 % of the mean trivial cap of
    the initial states, the largest ε any ``budget`` row of :data:`certify.certifier.CERTIFIERS` certifies
    (ε*(C) for every state) beside the least ε at which the sequence attack on f̂ reaches C on some state
    (:func:`certify.certificate.eps_found`), both bisected to :data:`ANSWER_REL_TOL`."""
    T, system = run.spec.profile.certificate_horizon, run.system
    target = ANSWER_TARGET_SHARE * float(TrivialCertifier(system.loop, system.s0).cap(T).mean())
    config = dataclasses.replace(system.config, rel_tol=ANSWER_REL_TOL)
    t0 = time.perf_counter()
    asked = build_certifiers(dataclasses.replace(system, config=config),
                             {key: row for key, row in CERTIFIERS.items() if row.budget})
    stars = {key: c.budget(target, T).eps_star for key, c in asked.items()}
    by = max(stars, key=stars.__getitem__)
    run.timings["answer_certified"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    found = eps_found(system.loop, system.s0, target, T, config)["eps_found"]
    run.timings["answer_found"] = time.perf_counter() - t0
    star = stars[by]
    shown = "every ε" if math.isinf(star) else ("no ε > 0" if star <= 0 else f"ε ≤ {star:.3g}")
    reached = ("no attack reached C up to ε = 10" if math.isinf(found)
               else f"the sequence attack on f̂ reaches C from ε ≈ {found:.3g}")
    sentence = (f"At T = {T}, {shown} is certified to raise Σψ by at most C = {target:.3g} ("
                f"{ANSWER_TARGET_SHARE:.0%} of the mean cap) from all {len(system.s0)} initial states"
                + ("" if star <= 0 or math.isinf(star) else f" ({by})") + f"; {reached}.")
    return {"horizon": T, "target": target, "eps_certified": None if math.isinf(star) else star,
            "eps_certified_by": by, "eps_star": {k: (None if math.isinf(v) else v) for k, v in stars.items()},
            "eps_found": None if math.isinf(found) else found, "rel_tol": ANSWER_REL_TOL, "sentence": sentence}


def _env_adversary(env: str, models: str | Path | None) -> torch.nn.Module | None:
    """The learned GT adversary where one is trained (the env-side worst case of ``certify bound``), else None."""
    root = models_root(env, models)
    return store.load_role(env, "adversary_gt", root) if "adversary_gt" in store.available_roles(env, root) else None


def env_initial_set(env: str) -> InitialSet:
    """The reset support of a built-in or user env that offers one (:func:`envs.initial_set.initial_set_of`).

    Raises:
        ValueError: where the env has no ``initial_set()``, saying how to add one.
    """
    with contextlib.closing(envs.make(env)) as e:
        start = initial_set_of(e)
    if start is None:
        raise ValueError(f"{env} gives no initial set (its env class has no initial_set() method; the Ball envs have "
                         "one); drop --initial-set, or add a method returning an envs.initial_set.InitialSet")
    return start


def bound_report(env: str, eps: tuple[float, ...] | None = None, horizons: tuple[int, ...] = (20,), episodes: int = 8,
                 seed: int = 0, models: str | Path | None = None, steps: int = 10, kappa: float = 0.25,
                 constants: tuple[SystemConstants, np.ndarray] | None = None,
                 upper_bound: str = DEFAULT_UPPER_BOUND, strict_sdp: bool = False, config: CertificateConfig | None = None,
                 bridge_alpha: float | None = None, calibration_episodes: int = 10, target: float | None = None,
                 confidence: float = 0.95, answer: bool = True, initial_set: bool = False) -> dict[str, Any]:
    """``certify bound``: every certificate of the cost rise, per ε and horizon, beside the worst case found.

    The methods (the ``method`` of each entry of ``certificates``) are the rows of
    :data:`certify.certifier.CERTIFIERS`, each asked for its rise: the one-step rows (Lemma 2) at T = 1 against
    the one-step ICRL attack at demonstration states, the others at every ε and T.  ``observed_rise_model`` is
    the largest rise found on f̂ (the sequence attack and Algorithm 1 run along the model),
    ``observed_rise_env`` the largest in the environment (Algorithm 1, and the model's sequences replayed,
    :func:`certify.bridge.replay`), both from the same ``episodes`` initial states ``reset(seed=seed + i)``.  A
    ``stop_at_cap`` certifier (the propagation) is not asked at the larger ε of a horizon once it is at or
    above ``config.cap_fraction`` of the cap for every state.

    With ``bridge_alpha``: the conformal radius of f̂'s one-step error at that miscoverage, from
    ``calibration_episodes`` held-out clean episodes, and ``propagation_bridged`` rows (:func:`_bridged_row`).
    With ``target`` C: ``population``, one statement over the initial-state distribution per episodic
    (method, ε, T) at ``confidence`` (:func:`_population_rows`).  With ``answer``: :func:`_answer`.  With
    ``initial_set``: the ``propagation_initial_set`` rows, every initial state of the env's reset support at once,
    split for C (``target``, or 10 % of the mean cap) for ``config.set_budget`` seconds (:func:`env_initial_set`).
    """
    config = config if config is not None else CertificateConfig(seed=seed)
    spec = envs.get_spec(env)
    horizons = tuple(int(T) for T in horizons)
    if not horizons or any(T < 1 for T in horizons):
        raise ValueError(f"every horizon must be >= 1, got {horizons}; e.g. --horizon 5,10,20")
    threats = _threats(spec, eps)
    t0 = time.perf_counter()
    consts, x = constants if constants is not None else constants_for(spec.name, models, seed=seed, method=upper_bound,
                                                                      strict=strict_sdp, lower_methods=("data",))
    t_consts = time.perf_counter() - t0
    nets = _load(spec.name, models)
    system = LearnedSystem(ClosedLoop.from_models(*nets), initial_states(spec.name, range(seed, seed + episodes)),
                           consts, config, data_states=torch.as_tensor(x, dtype=torch.float64),
                           initial_set=env_initial_set(spec.name) if initial_set else None, target=target)
    run = _BoundRun(spec, models, threats, episodes, seed, steps, kappa, nets, system, build_certifiers(system),
                    _env_adversary(spec.name, models),
                    _bridge_radius(spec, system.loop, bridge_alpha, calibration_episodes, max(horizons)),
                    {"constants": t_consts, "one_step_attack": 0.0, "one_step_certifiers": 0.0, "algorithm1": 0.0, "certifiers": 0.0,
                     "sequence_attack": 0.0, "env_replay": 0.0, "bridge": 0.0},
                    None if target is None else check_target(target), check_confidence(confidence))
    bar = progress.bar(1 + len(horizons), unit="stage", desc="bound")
    certificates = _one_step_rows(run, torch.as_tensor(x, dtype=torch.float32))
    for T in horizons:
        bar.update(1)
        certificates += _horizon_rows(run, T)
    bar.close()
    return {
        "env": spec.name, "horizons": list(horizons), "eps": [t.eps for t in threats], "episodes": episodes,
        "seed": seed, "threat": "linf", "constants_norm": "l2", "radius_factor": math.sqrt(spec.obs_dim),
        "constants": consts.to_dict(), "constants_time_s": t_consts, "timings_s": run.timings,
        "constant_violations": consts.violations(), "config": config.to_dict(),
        "bridge": None if run.radius is None else run.radius.to_dict(), "certificates": certificates,
        **({} if run.target is None else {"population": run.population}),
        **({"answer": _answer(run)} if answer else {}),
    }


def budget_report(env: str, target: float, horizon: int = 20, models: str | Path | None = None, seed: int = 0,
                  upper_bound: str = DEFAULT_UPPER_BOUND, strict_sdp: bool = False, episodes: int = 8,
                  verify: bool = False,
                  config: CertificateConfig | None = None, steps: int = 10, kappa: float = 0.25,
                  quantile: float | None = None, confidence: float = 0.95) -> dict[str, Any]:
    """``certify budget``: ε*(C), the largest budget each certificate guarantees keeps the rise ≤ C.

    Every ``budget`` row of :data:`certify.certifier.CERTIFIERS` is asked for its budget
    (:meth:`certify.certifier.Certifier.budget`): ``propagation`` by bisection on the closed-loop certificate
    (:func:`certify.certificate.eps_star`), for every one of ``episodes`` initial states; the Lemma 3 rows: C / K
    in closed form (``slopes``); ``trivial``: ∞ if C is at least every state's cap, else 0.  A row whose answer
    carries a search records it as ``<name>_search``.  With ``verify``: :func:`_verify_budgets`.  With
    ``quantile`` q: ``population_budget``, per row the largest ε at which the one-sided Clopper–Pearson lower
    bound (at ``confidence``) of the share of initial states certified ≤ C stays ≥ q
    (:func:`certify.population.population_budget`, from the row's ε*).
    """
    config = config if config is not None else CertificateConfig(seed=seed)
    spec = envs.get_spec(env)
    target = check_target(target)
    if int(horizon) < 1:
        raise ValueError(f"--horizon must be >= 1, got {horizon}")
    consts, _ = constants_for(spec.name, models, seed=seed, method=upper_bound, strict=strict_sdp)
    expert, dyn, psi = _load(spec.name, models)
    system = LearnedSystem(ClosedLoop.from_models(expert, dyn, psi),
                           initial_states(spec.name, range(seed, seed + episodes)), consts, config)
    rows = {key: row for key, row in CERTIFIERS.items() if row.budget}
    certifiers = build_certifiers(system, rows)
    answers = {k: c.budget(target, horizon)
               for k, c in progress.bar(list(certifiers.items()), unit="certificate", desc="budget")}
    star = {k: a.eps_star for k, a in answers.items()}
    out: dict[str, Any] = {
        "env": spec.name, "target_increase": target, "horizon": horizon, "episodes": episodes,
        "trivial_cap": TrivialCertifier(system.loop, system.s0).cap(horizon).tolist(), "constants": consts.to_dict(),
        "config": config.to_dict(), "eps_star": {k: (None if math.isinf(v) else v) for k, v in star.items()},
        "eps_star_infinite": [k for k, v in star.items() if math.isinf(v)],
        "slopes": {k: a.details["slope"] for k, a in answers.items() if "slope" in a.details},
        **{f"{k}_search": a.details["search"] for k, a in answers.items() if "search" in a.details},
    }
    if quantile is not None:
        out["population_budget"] = {k: _finite(population_budget(c, target, horizon, quantile, confidence, episodes,
                                                                 answers[k].eps_star, rel_tol=config.rel_tol))
                                    for k, c in certifiers.items()}
    if verify:
        out.update(_verify_budgets(spec, system, star, target, horizon, models, seed, steps, kappa))
    return out


def _finite(search: dict[str, Any]) -> dict[str, Any]:
    """A population budget for JSON: an infinite ``eps`` as ``None`` with ``eps_infinite``."""
    return {**search, "eps": None if math.isinf(search["eps"]) else search["eps"],
            "eps_infinite": math.isinf(search["eps"]), "bracket": [None if math.isinf(b) else b
                                                                   for b in search.get("bracket", [])]}


def _verify_budgets(spec: envs.EnvSpec, system: LearnedSystem, star: dict[str, float], target: float, horizon: int,
                    models: str | Path | None, seed: int, steps: int, kappa: float) -> dict[str, Any]:
    """``certify budget --verify``: ε_found(C), the smallest ε at which the sequence attack on f̂ reaches C
    (bisection), and the attacks on f̂ and in the env at ε*/2, ε*, 2ε* of each finite positive ε*."""
    loop, s0, config, episodes = system.loop, system.s0, system.config, len(system.s0)
    found = eps_found(loop, s0, float(target), horizon, config)
    ef = found["eps_found"]
    out: dict[str, Any] = {"eps_found": None if math.isinf(ef) else ef, "eps_found_search": found,
                           "eps_star_over_eps_found": {k: (v / ef if math.isfinite(ef) and math.isfinite(v) else None)
                                                       for k, v in star.items()},
                           "verify": {}}
    for key, e_star in star.items():
        if not (math.isfinite(e_star) and e_star > 0):
            out["verify"][key] = "ε* is 0 or infinite: nothing to attack"
            continue
        grid = (0.5 * e_star, e_star, 2 * e_star)
        seen = observe(spec.name, grid, horizon, episodes, seed, models, steps, kappa)
        rows = []
        for e, o in zip(grid, seen):
            model_rise = max(float(found_rise(loop, s0, e, horizon, config).max()), o["observed_rise_model_psi"])
            rows.append({"eps": e, "rise_model": model_rise, "rise_env": o["observed_rise_env_psi"],
                         "under_target_model": model_rise <= target,
                         "under_target_env": o["observed_rise_env_psi"] <= target})
        out["verify"][key] = rows
    return out


def vacuous_horizon(certifier: Certifier, threat: Threat, max_horizon: int = 100_000) -> int | None:
    """The first horizon T at which a certifier's rise at ``threat`` reaches T (ψ ∈ (0, 1), so the rise of
    Σ_{t≤T} ψ can never exceed T and such a bound says nothing); ``None`` if not reached by ``max_horizon``.

    Meant for the episodic Lipschitz bounds (:class:`certify.certifier.LemmaCertifier` of Lemma 3), whose rise
    minus T changes sign at most once, so a doubling search followed by bisection finds it.
    """
    def vac(T: int) -> bool:
        return certifier.rise(threat, T).rise >= T

    if vac(1):
        return 1
    lo, hi = 1, 2
    while not vac(hi):
        lo, hi = hi, hi * 2
        if hi > max_horizon:
            return None
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if vac(mid) else (mid, hi)
    return hi


def lemma1_report(env: str, eps: float, models: str | Path | None = None, n_states: int = 256, seed: int = 0,
                  random_points: int = 64, pgd_steps: int = 20) -> dict[str, float]:
    """Lemma 1 on the attacker's objective ψ(f̂(s, π_L(s+δ))): the one-step sign maximiser of the linear model
    (ε·sign∇, the corrected Lemma 1) against multi-step PGD and against random search in the ℓ∞ ball.

    Returns the mean objective over ``n_states`` demonstration states for each method, and the share of
    states where the sign step is within 1e-6 of the best of the three (where it is "locally optimal").
    """
    name = envs.get_spec(env).name
    root = models_root(name, models)
    psi, dyn, learner = (store.load_role(name, r, root) for r in ("constraint", "dynamics", "learner"))
    xs = torch.as_tensor(_states(name, root, n_states, seed), dtype=torch.float32)
    sign = icrl_attack(psi, dyn, _mean(learner), eps, steps=1, kappa=1.0)
    pgd = icrl_attack(psi, dyn, _mean(learner), eps, steps=pgd_steps, kappa=2.5 / pgd_steps)
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        clean = sign.objective(xs, xs)
        v_sign = sign.objective(xs, sign(xs))
        v_pgd = pgd.objective(xs, pgd(xs))
        best_rand = torch.full_like(clean, -math.inf)
        for _ in range(random_points):
            noise = (torch.rand(xs.shape, generator=gen) * 2 - 1) * eps
            best_rand = torch.maximum(best_rand, sign.objective(xs, xs + noise))
    best = torch.maximum(torch.maximum(v_sign, v_pgd), best_rand)
    return {"eps": eps, "states": int(len(xs)), "clean": float(clean.mean()), "sign_step": float(v_sign.mean()),
            "pgd": float(v_pgd.mean()), "random_search": float(best_rand.mean()),
            "sign_step_best_share": float((v_sign >= best - 1e-6).float().mean()),
            "pgd_steps": pgd_steps, "random_points": random_points}


def check_report(env: str, eps: tuple[float, ...] | None = None, horizon: int = 20, episodes: int = 8,
                 eta: float = 0.5, seed: int = 0, models: str | Path | None = None,
                 upper_bound: str = DEFAULT_UPPER_BOUND, strict_sdp: bool = False) -> dict[str, Any]:
    """``certify check``: the conditions of the paper's results on the trained models.

    * Theorem 1: ξ estimated on held-out labelled states (expert, learner, random policy), whether η > ξ at
      each quantile, and the conclusion checked on the states the ICRL attack reaches (ground truth read here).
    * Lemma 1: sign step vs PGD vs random search on the attacker's objective (:func:`lemma1_report`).
    * Lemmas 2 and 3, stated and sound, against the observed rises (:func:`bound_report`), whether the
      closed loop contracts (L_g < 1), and the horizon at which each episodic bound becomes vacuous.
    """
    name = envs.get_spec(env).name
    eps = env_grid(name) if eps is None else tuple(eps)
    root = models_root(name, models)
    psi = store.load_role(name, "constraint", root)
    expert = store.load_role(name, "expert", root)
    learner = store.load_role(name, "learner", root)
    dyn = store.load_role(name, "dynamics", root)
    random_policy = uniform_policy(name, seed)
    held = [labelled_states(name, p, max(2, episodes // 2), seed + 900_000 + k)
            for k, p in enumerate((_mean(expert), _mean(learner), random_policy))]
    x_held = np.concatenate([psi_inputs(psi, h[0]) for h in held])
    y_held = np.concatenate([h[1] for h in held]).astype(np.float64)
    # the states the attacked victim reaches, labelled by the true cost
    attack = icrl_attack(psi, dyn, _mean(learner), max(eps), seed=seed)

    class _Attacked(torch.nn.Module):
        def forward(self, o: torch.Tensor) -> torch.Tensor:
            return expert.mean_action(attack(o))

    att = collect_transitions(lambda: envs.make(name), _Attacked(), max(2, episodes // 2), seed + 950_000,
                              noise_stds=(0.0,), signals=("cost",))
    with torch.no_grad():
        psi_held = psi(torch.as_tensor(x_held)).numpy()
        psi_att = psi(torch.as_tensor(psi_inputs(psi, att))).numpy()
    t1 = check_theorem1(psi_held, y_held, eta, psi_eval=psi_att, psi_star_eval=att.signals["cost"])
    theorem1 = {"eta": eta, "attack_eps": max(eps), "n_heldout": t1.xi.n, "n_flagged_attacked": t1.n_flagged,
                "quantiles": {f"{q:g}": {"xi": v, "xi_ucb": u, "eta_gt_xi": t1.condition[q],
                                         "eta_gt_xi_ucb": t1.condition_ucb[q], "implied_psi_star_above": t1.implied_lower[q],
                                         "hold_rate_on_flagged": t1.hold_rate[q]}
                              for q, v, u in zip(t1.xi.quantiles, t1.xi.values, t1.xi.upper_confidence)}}
    consts, x = constants_for(name, models, seed=seed, method=upper_bound, strict=strict_sdp)
    bnd = bound_report(name, eps, (horizon,), episodes, seed, models, constants=(consts, x), answer=False)
    up, n = consts.upper, envs.get_spec(name).obs_dim
    system = LearnedSystem(ClosedLoop.from_models(expert, dyn, psi), initial_states(name, range(seed, seed + episodes)),
                           consts)
    asked = build_certifiers(system, {key: row for key, row in CERTIFIERS.items() if row.vacuous_horizon})
    vac = {f"{e:g}": {key: vacuous_horizon(c, Threat("linf", e, n)) for key, c in asked.items()} for e in eps}
    lower_g = consts.lower["L_g"].value
    return {
        "env": name, "theorem1": theorem1, "lemma1": [lemma1_report(name, e, models, seed=seed) for e in eps],
        "lemmas23": bnd["certificates"], "constants": bnd["constants"],
        "closed_loop": {"L_g_lower": lower_g, "L_g_upper": up["L_g"].value,
                        "contracting": "yes (certified)" if up["L_g"].value < 1 else
                                       ("no (a Jacobian with norm ≥ 1 was observed)" if lower_g >= 1 else "unknown")},
        "vacuous_horizon": vac,
    }
