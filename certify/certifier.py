"""The certifier seam: every certificate of the episodic cost rise answers the same two questions.

A :class:`Certifier` is asked, for a :class:`~certify.threat.Threat` and a horizon ``T``:

* :meth:`Certifier.rise`: an upper bound on the worst rise of the cost over ``T`` steps under that threat
  (:class:`CertifiedRise`);
* :meth:`Certifier.budget`: ε*(C), the largest budget for which that bound stays ≤ C (:class:`CertifiedBudget`).

Three kinds sit side by side under it, all about the learned system (ψ, f̂, π_E) of :mod:`certify.app.analysis`:

* :class:`LemmaCertifier`: a row of :data:`certify.bounds.LEMMAS` with the system's Lipschitz constants (the
  paper's Lemmas 2 and 3, as stated and in their sound forms; docs/theory.md, "Lemma 2", "Lemma 3"); the
  budget is ``C / K`` in closed form (docs/theory.md, "Inversion");
* :class:`PropagationCertifier`: backward bound propagation through the unrolled closed loop
  (:func:`certify.certificate.certify_loop`; docs/certificates.md, "Bound propagation"); the budget by
  bisection (:func:`certify.certificate.eps_star`);
* :class:`OneStepPropagationCertifier`: the same propagation through one step of the loop, at the
  demonstration states, beside the one-step Lemma 2 rows;
* :class:`InitialSetCertifier`: the same propagation from every initial state of the env's reset support at
  once, by branch and bound over the start region (:mod:`certify.initial_set`);
* :class:`TrivialCertifier`: the cap Σ_t (sup ψ − ψ(s_t^nom)), which no perturbation can exceed.

:func:`lipschitz_certifiers` builds the lemma certifiers of a :class:`~certify.lipschitz.composite.SystemConstants`
for the system's cost of a step, ``c(s, a) = ψ(f̂(s, a))`` with ψ a function of the state.

:data:`CERTIFIERS` is the one table of the certifiers the commands ask: a row per certifier says how it is built
from a :class:`LearnedSystem`, where the reports ask it (one step or per horizon; the budget; the vacuous
horizon), how it is drawn and which report columns its answers add.  ``certify bound``, ``budget`` and
``check``, their printed tables and their plots loop over it, so a new certifier is one class and one row.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from typing import Any, Protocol, runtime_checkable

import torch
from torch import Tensor

from certify.bounds import LEMMAS, BoundResult, Const, Lemma, check_horizon, epsilon_budget
from certify.certificate import (CertificateConfig, LoopCertificate, first_order_eps, certify_loop, check_target,
                                 eps_star, largest_certified_eps)
from certify.closed_loop import ClosedLoop
from certify.initial_set import InitialSetCertificate, certify_initial_set
from certify.lipschitz.composite import SystemConstants
from certify.lipschitz.result import LipschitzResult
from certify.threat import Threat
from envs.initial_set import InitialSet

__all__ = ["CertifiedRise", "CertifiedBudget", "Certifier", "LemmaCertifier", "PropagationCertifier",
           "OneStepPropagationCertifier", "ONE_STEP_STATES", "InitialSetCertifier", "TARGET_SHARE", "TrivialCertifier", "SYSTEM_LEMMAS",
           "lipschitz_certifiers", "LearnedSystem", "CertifierRow", "CERTIFIERS", "build_certifiers"]


@dataclasses.dataclass(frozen=True)
class CertifiedRise:
    """A certifier's answer to "how far can the threat raise the cost over ``horizon`` steps?".

    Attributes:
        certifier: the certifier's name (the ``method`` of its rows in the reports).
        threat: the threat asked about.
        horizon: ``T`` (1 for a one-step bound).
        rise: the certified bound of the worst rise (the largest over the initial states, if several).
        sound: a theorem (``True``) or a bound as the paper states it (``False``, not valid in general).
        per_state: the bound per initial state (``None`` if it does not depend on the state).
        details: what the certifier computed: ``equation`` and ``bound`` (a lemma), ``certificate``
            (the propagation's :class:`~certify.certificate.LoopCertificate`), ``cap`` (the trivial one).
    """

    certifier: str
    threat: Threat
    horizon: int
    rise: float
    sound: bool
    per_state: tuple[float, ...] | None = None
    details: Mapping[str, Any] = dataclasses.field(default_factory=dict, repr=False)


@dataclasses.dataclass(frozen=True)
class CertifiedBudget:
    """A certifier's answer to "up to which budget does the rise stay ≤ ``target``?".

    Attributes:
        certifier: the certifier's name.
        target: the rise C.
        horizon: ``T``.
        norm: the threat norm ε* is measured in.
        eps_star: ε*(C) (``inf``: no budget raises the bound by C).
        details: ``slope`` (a lemma's K), ``search`` (the propagation's bisection), ``cap`` (the trivial one).
    """

    certifier: str
    target: float
    horizon: int
    norm: str
    eps_star: float
    details: Mapping[str, Any] = dataclasses.field(default_factory=dict, repr=False)


@runtime_checkable
class Certifier(Protocol):
    """What ``certify bound``, ``budget`` and ``check`` ask of every certificate.

    Attributes:
        name: the certifier's name.
        dim: the observation dimension of the system it certifies (every threat must have it).
    """

    name: str
    dim: int

    def rise(self, threat: Threat, horizon: int) -> CertifiedRise:
        """The certified bound of the worst rise of the cost over ``horizon`` steps under ``threat``."""
        ...

    def budget(self, target: float, horizon: int, norm: str = "linf") -> CertifiedBudget:
        """ε*(target): the largest budget in ``norm`` whose certified rise over ``horizon`` steps is ≤ target."""
        ...


def _check_threat(name: str, dim: int, threat: Threat, norms: tuple[str, ...] = ("l2", "linf")) -> None:
    if not isinstance(threat, Threat):
        raise TypeError(f"{name} takes a certify.threat.Threat(norm, eps, dim), got {type(threat).__name__}.")
    if threat.dim != dim:
        raise ValueError(f"the threat has dimension {threat.dim} but the system {name} certifies observes {dim} "
                         "numbers; build the threat with the observation dimension.")
    if threat.norm not in norms:
        raise ValueError(f"{name} certifies {'/'.join(norms)} threats only, got a {threat.norm} threat.")


@dataclasses.dataclass(frozen=True)
class LemmaCertifier:
    """A Lipschitz lemma (a row of :data:`certify.bounds.LEMMAS`) with the constants of one system.

    Attributes:
        lemma: the row.
        constants: its constants, by the row's names.
        dim: the observation dimension.
        norm: the constants' norm if any is a bare float.
    """

    lemma: Lemma
    constants: Mapping[str, Const]
    dim: int
    norm: str | None = None

    @property
    def name(self) -> str:
        """The lemma's key."""
        return self.lemma.key

    def bound(self, threat: Threat, horizon: int) -> BoundResult:
        """The lemma's bound (nominal 0, so its value is the rise) at ``threat`` and ``horizon``.

        Raises:
            ValueError: for a threat of another dimension, a bad horizon, or a horizon other than 1 for a
                one-step lemma.
        """
        _check_threat(self.name, self.dim, threat)
        T = check_horizon(horizon, "horizon")
        if not self.lemma.episodic and T != 1:
            raise ValueError(f"{self.name} is a one-step bound ({self.lemma.lemma}); ask it about horizon 1, got {T}.")
        return self.lemma.bound(0.0, self.constants, threat, T if self.lemma.episodic else None, norm=self.norm)

    def rise(self, threat: Threat, horizon: int) -> CertifiedRise:
        """``K ε``, the lemma's bound of the rise (:meth:`certify.bounds.BoundResult.increase`)."""
        b = self.bound(threat, horizon)
        return CertifiedRise(self.name, threat, int(horizon), b.increase(), self.lemma.form == "sound",
                             details={"equation": b.equation, "bound": b})

    def budget(self, target: float, horizon: int, norm: str = "linf") -> CertifiedBudget:
        """``ε* = C / K`` (:func:`certify.bounds.epsilon_budget`)."""
        b = self.bound(Threat(norm, 1.0, self.dim), horizon)  # type: ignore[arg-type]
        return CertifiedBudget(self.name, check_target(target), int(horizon), norm, epsilon_budget(b, target),
                               details={"slope": b.slope})


def _loop_threat(name: str, loop: ClosedLoop, threat: Threat) -> None:
    _check_threat(name, loop.state_dim, threat, norms=("linf",))


def _linf_only(name: str, norm: str) -> None:
    if norm != "linf":
        raise ValueError(f"{name} certifies linf threats only (the δ_t are boxes), got norm {norm!r}.")


@dataclasses.dataclass(frozen=True, eq=False)
class PropagationCertifier:
    """Bound propagation through the unrolled closed loop from given initial states (ℓ∞ threats).

    Attributes:
        loop: the learned closed loop.
        s0: the initial states ``(B, n)``.
        config: how the propagation (and the budget's bisection) is run.
        disturbance: the model-error radius of every step (0: the model's own loop).
    """

    loop: ClosedLoop
    s0: Tensor
    config: CertificateConfig = CertificateConfig()
    disturbance: Tensor | float = 0.0
    name: str = "propagation"

    @property
    def dim(self) -> int:
        """The loop's state (observation) dimension."""
        return self.loop.state_dim

    def rise(self, threat: Threat, horizon: int) -> CertifiedRise:
        """``min(propagation, cap)`` per initial state (:func:`certify.certificate.certify_loop` without the
        attack, in the chunks of initial states and on the backend of ``config.executor``);
        ``details["certificate"]`` is the :class:`~certify.certificate.LoopCertificate`."""
        _loop_threat(self.name, self.loop, threat)
        T = check_horizon(horizon, "horizon")
        cert: LoopCertificate = certify_loop(self.loop, self.s0, threat.eps, T, self.config, self.disturbance,
                                             attack=False)
        certified = cert.certified
        return CertifiedRise(self.name, threat, T, float(certified.max()), True, tuple(certified.tolist()),
                             details={"certificate": cert})

    def budget(self, target: float, horizon: int, norm: str = "linf") -> CertifiedBudget:
        """ε*(C) by bisection on the certificate (:func:`certify.certificate.eps_star`)."""
        _linf_only(self.name, norm)
        T = check_horizon(horizon, "horizon")
        search = eps_star(self.loop, self.s0, check_target(target), T, self.config, self.disturbance)
        return CertifiedBudget(self.name, float(target), T, norm, search["eps_star"], details={"search": search})


@dataclasses.dataclass(frozen=True, eq=False)
class OneStepPropagationCertifier:
    """Bound propagation through one step of the closed loop, at given states (ℓ∞ threats, horizon 1).

    The bound of ψ(f̂(s, clamp(π(s + δ)))) − ψ(f̂(s, clamp(π(s)))) over ‖δ‖∞ ≤ ε per state s: the cost of the
    step at the true state, beside the one-step Lemma 2 rows (the ``incurred`` form), capped by
    sup ψ − ψ(s_1^nom).  Certified at the data states in the chunks of ``config.executor`` (one step is cheap
    enough to certify all of them), with the sequence attack at T = 1 on the same loop for the rise found per
    state.

    Attributes:
        loop: the learned closed loop.
        states: the states ``(B, n)`` (the demonstration states of ``certify bound``; ``None``: none given).
        config: how the propagation and the attack are run, and in which chunks of states, where (without its
            split budget: one step over many chunks of data states is not split).
    """

    loop: ClosedLoop
    states: Tensor | None
    config: CertificateConfig = CertificateConfig()
    name: str = "propagation_one_step"

    @property
    def dim(self) -> int:
        """The loop's state (observation) dimension."""
        return self.loop.state_dim

    def rise(self, threat: Threat, horizon: int) -> CertifiedRise:
        """``min(propagation, cap)`` per state at T = 1; ``details["found"]`` is the sequence attack's rise per
        state on the same loop, ``details["certificate"]`` the :class:`~certify.certificate.LoopCertificate`.

        Raises:
            ValueError: for a horizon other than 1, a threat the loop does not take, or no states.
        """
        _loop_threat(self.name, self.loop, threat)
        if check_horizon(horizon, "horizon") != 1:
            raise ValueError(f"{self.name} is a one-step bound; ask it about horizon 1, got {horizon}")
        if self.states is None or len(self.states) == 0:
            raise ValueError(f"{self.name} needs the states to certify at: build the LearnedSystem with "
                             "data_states (the demonstration states)")
        config = dataclasses.replace(self.config, split_budget=0.0)  # a split budget per chunk would add up
        cert = certify_loop(self.loop, torch.as_tensor(self.states, dtype=torch.float64), threat.eps, 1, config)
        certified = cert.certified
        return CertifiedRise(self.name, threat, 1, float(certified.max()), True, tuple(certified.tolist()),
                             details={"certificate": cert, "found": cert.found})

    def budget(self, target: float, horizon: int, norm: str = "linf") -> CertifiedBudget:
        """ε*(C) of the one step by bisection (:func:`certify.certificate.eps_star`; horizon 1)."""
        _linf_only(self.name, norm)
        if check_horizon(horizon, "horizon") != 1 or self.states is None:
            raise ValueError(f"{self.name} is a one-step bound at given states; ask it about horizon 1")
        search = eps_star(self.loop, self.states, check_target(target), 1, self.config)
        return CertifiedBudget(self.name, float(target), 1, norm, search["eps_star"], details={"search": search})


#: The target rise C of a certifier that needs one and was given none, as a share of the mean trivial cap of the
#: initial states (the answer of ``certify bound`` asks at the same C).
TARGET_SHARE = 0.1


@dataclasses.dataclass(frozen=True, eq=False)
class InitialSetCertifier:
    """Bound propagation from every initial state of an env's reset support at once (ℓ∞ threats).

    :func:`certify.initial_set.certify_initial_set` splits the start region until every box is certified ≤ C or
    ``config.set_budget`` seconds are spent; the rise is the largest bound over the boxes, sound for every
    initial state of the support.

    Attributes:
        loop: the learned closed loop.
        start: the env's initial set (:class:`envs.initial_set.InitialSet`).
        s0: initial states of the support (``reset(seed=i)``), whose mean trivial cap sets the default C.
        config: how each propagation is run, and the search's budget and box bound (``set_budget``, ``set_boxes``,
            ``set_bound``).
        target: C (``None``: :data:`TARGET_SHARE` of the mean cap of ``s0`` at the horizon asked).
    """

    loop: ClosedLoop
    start: InitialSet
    s0: Tensor
    config: CertificateConfig = CertificateConfig()
    target: float | None = None
    name: str = "propagation_initial_set"

    @property
    def dim(self) -> int:
        """The loop's state (observation) dimension."""
        return self.loop.state_dim

    def target_at(self, horizon: int) -> float:
        """C at ``horizon``: the given target, or :data:`TARGET_SHARE` of the mean trivial cap of ``s0``."""
        if self.target is not None:
            return check_target(self.target)
        return TARGET_SHARE * float(self.loop.trivial_cap(torch.as_tensor(self.s0, dtype=torch.float64),
                                                          check_horizon(horizon, "horizon")).mean())

    def certify(self, eps: float, horizon: int, target: float | None = None) -> InitialSetCertificate:
        """The branch and bound at one (ε, T) and C (default :meth:`target_at`)."""
        return certify_initial_set(self.loop, self.start, eps, horizon,
                                   self.target_at(horizon) if target is None else target, self.config,
                                   budget_s=self.config.set_budget, max_boxes=self.config.set_boxes,
                                   method=self.config.set_bound)

    def rise(self, threat: Threat, horizon: int) -> CertifiedRise:
        """The largest bound over the boxes; ``details["certificate"]`` is the
        :class:`~certify.initial_set.InitialSetCertificate` (its share of the reset distribution certified ≤ C)."""
        _loop_threat(self.name, self.loop, threat)
        cert = self.certify(threat.eps, check_horizon(horizon, "horizon"))
        return CertifiedRise(self.name, threat, int(horizon), cert.certified_rise, True, details={"certificate": cert})

    def budget(self, target: float, horizon: int, norm: str = "linf") -> CertifiedBudget:
        """ε*(C) over the whole set: the largest ε whose search certifies every box ≤ C (bisection,
        :func:`certify.certificate.largest_certified_eps`; each step a whole search)."""
        _linf_only(self.name, norm)
        T, c = check_horizon(horizon, "horizon"), check_target(target)
        evals: list[dict[str, float]] = []

        def ok(eps: float) -> bool:
            cert = self.certify(eps, T, c)
            evals.append({"eps": eps, "certified_rise": cert.certified_rise, "share": cert.box_share_certified})
            return cert.certified_rise <= c

        guess = min(10.0, first_order_eps(self.loop, self.s0, c, T))
        lo, hi = largest_certified_eps(ok, guess, 10.0, self.config.rel_tol)
        return CertifiedBudget(self.name, c, T, norm, lo, details={"search": {"eps_star": lo, "bracket": [lo, hi],
                                                                              "evaluations": evals}})


@dataclasses.dataclass(frozen=True, eq=False)
class TrivialCertifier:
    """The cap Σ_t (sup ψ − ψ(s_t^nom)) from given initial states: no perturbation raises the cost more.

    Attributes:
        loop: the learned closed loop.
        s0: the initial states ``(B, n)``.
    """

    loop: ClosedLoop
    s0: Tensor
    name: str = "trivial"

    @property
    def dim(self) -> int:
        """The loop's state (observation) dimension."""
        return self.loop.state_dim

    def cap(self, horizon: int) -> Tensor:
        """The cap per initial state, ``(B,)`` (:meth:`certify.closed_loop.ClosedLoop.trivial_cap`)."""
        return self.loop.trivial_cap(torch.as_tensor(self.s0, dtype=torch.float64), check_horizon(horizon, "horizon"))

    def rise(self, threat: Threat, horizon: int) -> CertifiedRise:
        """The largest cap over the initial states (the same for every ε)."""
        _loop_threat(self.name, self.loop, threat)
        cap = self.cap(horizon)
        return CertifiedRise(self.name, threat, int(horizon), float(cap.max()), True, tuple(cap.tolist()),
                             details={"cap": cap})

    def budget(self, target: float, horizon: int, norm: str = "linf") -> CertifiedBudget:
        """∞ if C is at least every state's cap (no ε can raise the cost by C), else 0."""
        _linf_only(self.name, norm)
        cap = self.cap(horizon)
        c = check_target(target)
        return CertifiedBudget(self.name, c, int(horizon), norm, math.inf if bool((cap <= c).all()) else 0.0,
                               details={"cap": cap})


#: The lemma rows that apply to the learned system, per what ψ reads (:data:`icrl.rl.transition.PSI_INPUTS`): the
#: report's name of each bound → (the :data:`certify.bounds.LEMMAS` row, its constants from the system's).
#: ``lemma3_sound`` is, for every ψ, the sound bound of the loop's own sum Σ_t ψ(x_t) at the true states.
#:
#: * ``"state"``: a step's cost is ``c(s, a) = ψ(f̂(s, a))``, so ``L_c,s = L_ψ L_f,s`` (the paper's state-only
#:   constant), ``L_h = L_ψ L_g`` (for ``c(s+δ, π(s+δ))``) and ``L_ψ L_o`` (for the cost at the true state,
#:   ``c(s, π(s+δ))``); Lemma 3 counts ψ at the states reached.
#: * ``"state_action"``: ψ(s, a) itself, with ``L_h ≤ L_ψ,s + L_ψ,a L_π``.
#: * ``"transition"``: ``c(s, a) = ψ(s, f̂(s, a))``, with ψ's blocks ``L_ψ,s`` (of s_t) and ``L_ψ,s'`` (of s_{t+1}):
#:   ``L_c,s ≤ L_ψ,s + L_ψ,s' L_f,s``, ``L_h ≤ L_ψ,s + L_ψ,s' L_g``, and ``L_ψ,s' L_o`` at the true state.
#:
#: docs/theory.md, "Lemma 2", "Lemma 3".
SystemLemma = tuple[str, Callable[[Mapping[str, LipschitzResult]], dict[str, Const]]]
SYSTEM_LEMMAS: dict[str, dict[str, SystemLemma]] = {
    "state": {
        "lemma2_paper": ("lemma2_paper", lambda up: {"L_psi": up["L_psi_s"].value * up["L_f_s"].value}),
        "lemma2_sound": ("lemma2_sound", lambda up: {"L_h": up["L_psi_s"].value * up["L_g"].value}),
        "lemma2_sound_incurred": ("lemma2_sound_incurred",
                                  lambda up: {"L_psi_a": up["L_psi_s"].value, "L_pi": up["L_o"].value}),
        "lemma3_paper": ("lemma3_paper", lambda up: {"L_psi": up["L_psi_s"], "L_f": up["L_g"]}),
        "lemma3_sound": ("lemma3_sound", lambda up: {"L_psi": up["L_psi_s"], "L_g": up["L_g"], "L_o": up["L_o"]}),
    },
    "state_action": {
        "lemma2_paper": ("lemma2_paper", lambda up: {"L_psi": up["L_psi_s"]}),
        "lemma2_sound": ("lemma2_sound", lambda up: {"L_h": up["L_h"]}),
        "lemma2_sound_incurred": ("lemma2_sound_incurred", lambda up: {"L_psi_a": up["L_psi_a"], "L_pi": up["L_pi"]}),
        "lemma3_paper": ("lemma3_paper", lambda up: {"L_psi": up["L_psi_s"], "L_f": up["L_g"]}),
        "lemma3_sound": ("lemma3_sound_state_action",
                         lambda up: {"L_h": up["L_h"], "L_psi_a": up["L_psi_a"], "L_pi": up["L_pi"], "L_g": up["L_g"],
                                     "L_o": up["L_o"]}),
    },
    "transition": {
        "lemma2_paper": ("lemma2_paper",
                         lambda up: {"L_psi": up["L_psi_s"].value + up["L_psi_n"].value * up["L_f_s"].value}),
        "lemma2_sound": ("lemma2_sound",
                         lambda up: {"L_h": up["L_psi_s"].value + up["L_psi_n"].value * up["L_g"].value}),
        "lemma2_sound_incurred": ("lemma2_sound_incurred",
                                  lambda up: {"L_psi_a": up["L_psi_n"].value, "L_pi": up["L_o"].value}),
        "lemma3_paper": ("lemma3_paper",
                         lambda up: {"L_psi": up["L_psi_s"].value + up["L_psi_n"].value, "L_f": up["L_g"].value}),
        "lemma3_sound": ("lemma3_sound_transition",
                         lambda up: {"L_psi_s": up["L_psi_s"], "L_psi_n": up["L_psi_n"], "L_g": up["L_g"],
                                     "L_o": up["L_o"]}),
    },
}


def lipschitz_certifiers(consts: SystemConstants, dim: int, psi_input: str = "state") -> dict[str, LemmaCertifier]:
    """The lemma certifiers of :data:`SYSTEM_LEMMAS` with the upper bounds of ``consts``.

    Args:
        consts: the system's constants (one norm), computed for a ψ of ``psi_input``.
        dim: the observation dimension.
        psi_input: what ψ reads of a transition (``consts.psi_input`` where it is recorded).

    Raises:
        ValueError: for an unknown ``psi_input``.
    """
    if psi_input not in SYSTEM_LEMMAS:
        raise ValueError(f"psi_input must be one of {', '.join(SYSTEM_LEMMAS)}, got {psi_input!r}")
    return {key: LemmaCertifier(LEMMAS[row], constants(consts.upper), int(dim), norm=consts.norm)
            for key, (row, constants) in SYSTEM_LEMMAS[psi_input].items()}


# -- the table of certifiers ----------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True, eq=False)
class LearnedSystem:
    """What every certifier of :data:`CERTIFIERS` is built from.

    Attributes:
        loop: the learned closed loop s' = f̂(s, π_E(s + δ)), cost ψ.
        s0: the initial states ``(B, n)`` its certificates start from.
        constants: the system's Lipschitz constants (one norm), for the lemma certifiers.
        config: how a propagation (and its budget's bisection) is run.
        data_states: the demonstration states ``(M, n)`` the one-step rows are asked at (``None``: not given;
            a one-step propagation then refuses to answer).
        initial_set: the env's reset support (``None``: not given, and the initial-set row does not apply).
        target: the target rise C the initial-set row splits its region for (``None``: :data:`TARGET_SHARE` of
            the mean cap).
    """

    loop: ClosedLoop
    s0: Tensor
    constants: SystemConstants
    config: CertificateConfig = CertificateConfig()
    data_states: Tensor | None = None
    initial_set: InitialSet | None = None
    target: float | None = None

    @property
    def dim(self) -> int:
        """The observation dimension n."""
        return self.loop.state_dim


def _no_columns(_answer: CertifiedRise | None, _found: LoopCertificate | None) -> dict[str, Any]:
    return {}


def _equation(answer: CertifiedRise | None, _found: LoopCertificate | None) -> dict[str, Any]:
    return {} if answer is None else {"equation": answer.details["equation"]}


def _propagation_columns(answer: CertifiedRise | None, found: LoopCertificate | None) -> dict[str, Any]:
    """The propagation's columns: what the CROWN pass gave before the cap and before slope optimisation, how many
    states it brought below the cap, whether it held per state against the sequence attack, its time, and the
    per-state numbers; for a horizon's larger ε that were not propagated, the per-state check against the cap."""
    if found is None:
        raise ValueError("the propagation's columns compare it with the sequence attack at the same (ε, T); pass "
                         "that attack's LoopCertificate (certify_loop(..., propagate=False))")
    cert = found if answer is None else dataclasses.replace(answer.details["certificate"], found=found.found,
                                                           found_deltas=found.found_deltas)
    held = bool((cert.certified >= found.found - 1e-9).all())
    if answer is None:
        return {"held_per_state": held, "per_state": cert.to_dict()["per_state"]}
    return {"propagation_only": float(cert.propagation.max()), "crown_only": float(cert.crown_only.max()),
            "tighter_than_trivial": sum(t == "propagation" for t in cert.tighter), "states": len(cert.tighter),
            "held_per_state": held, "time_s": cert.time_s, "per_state": cert.to_dict()["per_state"]}


#: How many of the data states the one-step propagation certifies (the first ones; ``certify bound`` draws them at
#: random from the demonstrations).  Measured on Ball-Circle: 256 states take 20 s per ε on a busy 2-core machine.
ONE_STEP_STATES = 32


def _one_step_columns(answer: CertifiedRise | None, _found: LoopCertificate | None) -> dict[str, Any]:
    """The one-step propagation's columns: the rise the sequence attack found on the same (clamped) loop at the
    same states, whether the certificate held per state against it, how many states it brought below the cap,
    and its time."""
    if answer is None:
        return {}
    cert: LoopCertificate = answer.details["certificate"]
    return {"found_on_loop": float(cert.found.max()), "held_per_state": bool((cert.certified >= cert.found - 1e-9).all()),
            "tighter_than_trivial": sum(t == "propagation" for t in cert.tighter), "states": len(cert.tighter),
            "time_s": cert.time_s}


def _propagation_at_cap(answer: CertifiedRise, cap_fraction: float) -> bool:
    cert: LoopCertificate = answer.details["certificate"]
    return bool((cert.propagation >= cap_fraction * cert.trivial).all())


def _propagation_note(row: Mapping[str, Any]) -> str:
    return (f"{row['tighter_than_trivial']}/{row['states']} below cap, {row['time_s']:.1f} s"
            + (", vacuous" if row["vacuous"] else ""))


def _initial_set_columns(answer: CertifiedRise | None, _found: LoopCertificate | None) -> dict[str, Any]:
    """The initial-set row's columns: C, the set bound used, the share of the reset distribution certified ≤ C, the
    number of boxes and each box (``box_list``: its corners in the start parameter, bound, probability and whether
    the bound is its own), whether the search finished, the rise the sequence attack found from the worst boxes,
    and its time."""
    if answer is None:
        return {}
    cert: InitialSetCertificate = answer.details["certificate"]
    return {"target": cert.target, "set_bound": cert.method, "box_share_certified": cert.box_share_certified,
            "boxes": len(cert.boxes), "evaluated": cert.evaluated, "complete": cert.complete,
            "found_in_set": cert.found, "time_s": cert.time_s,
            "box_list": [dataclasses.asdict(b) for b in cert.boxes]}


def _initial_set_note(row: Mapping[str, Any]) -> str:
    return (f"{row['box_share_certified']:.1%} of the reset distribution ≤ C = {row['target']:.3g}, {row['boxes']} "
            f"boxes{'' if row['complete'] else ' (budget spent)'}, {row['time_s']:.1f} s")


def _lemma(key: str) -> Callable[[LearnedSystem], Certifier]:
    def build(system: LearnedSystem) -> Certifier:
        return lipschitz_certifiers(system.constants, system.dim, system.constants.psi_input)[key]
    return build


@dataclasses.dataclass(frozen=True)
class CertifierRow:
    """One certifier of :data:`CERTIFIERS`: how it is built, where the commands ask it, how it is shown.

    Attributes:
        label: its name in plots.
        build: the certifier of a :class:`LearnedSystem`.
        one_step: asked at T = 1 only, against the one-step ICRL attack at demonstration states (the Lemma 2
            rows, capped at 1), instead of at every horizon against the attacks on whole episodes.
        incurred: for a one-step row, it bounds the cost at the true state, ``ψ(f̂(s, π(s+δ)))``, and is
            compared with that rise; else the cost at the perturbed state (the paper's literal objective).
        budget: ``certify budget`` asks it for ε*(C).
        stop_at_cap: ``(answer, cap_fraction) → bool``: whether its answer is at least ``cap_fraction`` of the cap
            for every state; once it is at some ε, the larger ε of that horizon are not asked, since the cap is
            the certificate there (``None``: always asked).
        skipped: the status of its rows that ``stop_at_cap`` left out, before the reason.
        vacuous_horizon: ``certify check`` reports the horizon from which its bound exceeds T (an episodic
            Lipschitz bound, whose rise minus T changes sign once).
        is_cap: it is the cap itself (its rows are never "vacuous").
        style: ``(colour, line style)`` of its curves (matplotlib).
        columns: the extra report columns of an answer at one (ε, T), from the answer (``None`` where
            ``stop_at_cap`` skipped it) and the sequence attack's :class:`~certify.certificate.LoopCertificate`
            there (its found rise and sequences per state; ``None`` for a one-step row).
        note: the note of a row in the printed table (default: "vacuous" where it is).
        applies: whether the row is built for a system (e.g. only where the env gives its initial set).
        population: its per-state answers enter the statements over the initial-state distribution
            (``certify bound --target-cost``); a row that covers the distribution itself says so in its columns.
    """

    label: str
    build: Callable[[LearnedSystem], Certifier]
    one_step: bool = False
    incurred: bool = False
    budget: bool = False
    stop_at_cap: Callable[[CertifiedRise, float], bool] | None = None
    skipped: str = "not asked"
    vacuous_horizon: bool = False
    is_cap: bool = False
    style: tuple[str, str] = ("k", "-")
    columns: Callable[[CertifiedRise | None, LoopCertificate | None], dict[str, Any]] = _no_columns
    note: Callable[[Mapping[str, Any]], str] | None = None
    applies: Callable[[LearnedSystem], bool] = lambda _system: True
    population: bool = True


#: The certifiers, by the ``method`` name of their report rows, in report order.
CERTIFIERS: dict[str, CertifierRow] = {
    "lemma2_paper": CertifierRow("Lemma 2, as stated", _lemma("lemma2_paper"), one_step=True, style=("C1", ":"),
                                 columns=_equation),
    "lemma2_sound": CertifierRow("Lemma 2, sound", _lemma("lemma2_sound"), one_step=True, style=("C3", ":"),
                                 columns=_equation),
    "lemma2_sound_incurred": CertifierRow("Lemma 2, sound, incurred cost", _lemma("lemma2_sound_incurred"),
                                          one_step=True, incurred=True, style=("C5", ":"), columns=_equation),
    "propagation_one_step": CertifierRow("one step, certified (propagation)",
                                         lambda s: OneStepPropagationCertifier(
                                             s.loop, None if s.data_states is None else s.data_states[:ONE_STEP_STATES],
                                             s.config),
                                         one_step=True, incurred=True, style=("C0", ":"), columns=_one_step_columns,
                                         note=_propagation_note),
    "lemma3_paper": CertifierRow("Lemma 3, as stated", _lemma("lemma3_paper"), budget=True, vacuous_horizon=True,
                                 style=("C1", ":"), columns=_equation),
    "lemma3_sound": CertifierRow("Lemma 3, sound", _lemma("lemma3_sound"), budget=True, vacuous_horizon=True,
                                 style=("C3", ":"), columns=_equation),
    "propagation": CertifierRow("certified (propagation, capped)",
                                lambda s: PropagationCertifier(s.loop, s.s0, s.config), budget=True,
                                stop_at_cap=_propagation_at_cap, skipped="not propagated", style=("C0", "-"),
                                columns=_propagation_columns, note=_propagation_note),
    "propagation_initial_set": CertifierRow("certified over the initial set (propagation, capped)",
                                            lambda s: InitialSetCertifier(s.loop, s.initial_set, s.s0, s.config,
                                                                          s.target),
                                            style=("C2", "-"), columns=_initial_set_columns, note=_initial_set_note,
                                            applies=lambda s: s.initial_set is not None, population=False),
    "trivial": CertifierRow("trivial cap", lambda s: TrivialCertifier(s.loop, s.s0), budget=True, is_cap=True,
                            style=("0.5", "--")),
}


def build_certifiers(system: LearnedSystem, rows: Mapping[str, CertifierRow] | None = None) -> dict[str, Certifier]:
    """Every certifier of ``rows`` (default :data:`CERTIFIERS`) built on ``system``, by name."""
    return {key: row.build(system) for key, row in (CERTIFIERS if rows is None else rows).items()
            if row.applies(system)}
