"""The bridge to the real environment: the certificate with a conformal model-error disturbance, and how
often the real environment stays inside it along attacked episodes.

The model certificate bounds the rise of Σψ over T steps of the learned loop f̂.  For the real environment f,
write ``f(s, a) = f̂(s, a) + w`` with ``w`` the model error; :mod:`certify.conformal` gives a box
``|w_i| ≤ r_i`` that one transition of the victim's clean distribution falls in with probability ≥ 1 − α.
On the event E that *every* transition of the attacked and of the clean real episode falls in the box, both
real trajectories are trajectories of the loop with ``w_t ∈ B∞(r)``:

    Σψ(real attacked) ≤ U := max over δ_t ∈ B∞(ε), w_t ∈ B∞(r) of Σψ(s_t)       (and ≤ T, since ψ < 1)
    Σψ(real clean)    ≥ L := min over δ_t = 0,      w_t ∈ B∞(r) of Σψ(s_t)

so the real rise is ≤ min(U, T) − L: the *bridged certificate* (:func:`bridged_certificate`, with CROWN's U
and L).  E has probability ≥ 1 − 2Tα by the union bound over the 2T transitions — if every one of them is
exchangeable with the calibration data.  The attacked ones are not (the attack drives the system off the
victim's distribution), so :func:`measure_bridge` replays attacks in the real environment and measures
(a) the one-step coverage along attacked episodes and (b) the fraction of attacked episodes whose real rise
is within the certificate.  ``docs/bridge.md`` states all of this in prose.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from collections.abc import Callable, Sequence

import numpy as np
import torch
from torch import Tensor

import envs
from certify.closed_loop import ClosedLoop
from certify.conformal import ConformalRadius, covered, one_step_errors
from icrl.demonstrations import HELDOUT_SEED_OFFSET
from certify.propagation.crown import crown_bounds, upper_bound
from certify.propagation.loop import unrolled_graph
from icrl.demonstrations import Demonstrations, collect

__all__ = ["CALIBRATION_SEED", "collect_calibration", "initial_states", "Replay", "replay",
           "BridgedCertificate", "bridged_certificate", "AttackCoverage", "measure_bridge"]

#: First reset seed of the calibration episodes: disjoint from the demonstrations f̂ is fitted to
#: (seeds 0 … 99 by default) and from the held-out evaluation episodes (``HELDOUT_SEED_OFFSET`` …).
CALIBRATION_SEED = HELDOUT_SEED_OFFSET + 100_000


def _loop_policy(loop: ClosedLoop) -> Callable[[Tensor], Tensor]:
    """The loop's deployed action clamp(π(o)) as a float32 batch policy (what the certificate is about)."""
    def policy(obs: Tensor) -> Tensor:
        with torch.no_grad():
            return loop.action(obs.double()).float()
    return policy


def collect_calibration(env: str, loop: ClosedLoop, episodes: int = 10, max_steps: int = 200,
                        seed: int = CALIBRATION_SEED) -> Demonstrations:
    """Clean episodes of the victim in the real env, for calibration: episode ``i`` reset with ``seed + i``.

    The victim acts with the loop's own deterministic action.  The default seeds are disjoint from every
    episode f̂ is trained or early-stopped on (``certify collect``'s seeds 0 … 99), so the transitions are
    held out from f̂, as :func:`certify.conformal.calibrate` requires.
    """
    name = envs.get_spec(env).name
    if int(max_steps) < 1:
        raise ValueError(f"max_steps must be >= 1, got {max_steps}")
    return collect(lambda: envs.make(name, max_episode_steps=int(max_steps)), _loop_policy(loop), int(episodes),
                   int(seed))


def initial_states(env: str, seeds: Sequence[int]) -> Tensor:
    """The real initial states ``reset(seed=i)`` for each ``i`` in ``seeds``, ``(B, n)`` float64."""
    name = envs.get_spec(env).name
    with contextlib.closing(envs.make(name)) as e:
        return torch.as_tensor(np.stack([np.asarray(e.reset(seed=int(i))[0], dtype=np.float64) for i in seeds]))


@dataclasses.dataclass(frozen=True, eq=False)
class Replay:
    """Real-env episodes with a fixed perturbation sequence fed to the victim.

    Attributes:
        states: s_0 … s_T of the real env, ``(B, T + 1, n)`` (NaN after an episode ended early).
        actions: a_0 … a_{T−1}, ``(B, T, m)`` (NaN after the end).
        errors: the model error s_{t+1} − f̂(s_t, a_t), ``(B, T, n)`` (NaN after the end).
        psi: ψ(s_1) … ψ(s_T), ``(B, T)`` (0 after the end, so that sums are over the steps taken).
        length: the number of steps taken, ``(B,)`` (< T when the env terminated).
        deltas: the perturbations fed, ``(B, T, n)`` (0 after the end; ``None`` for a clean replay).
    """

    states: Tensor
    actions: Tensor
    errors: Tensor
    psi: Tensor
    length: Tensor
    deltas: Tensor | None = None

    @property
    def psi_sum(self) -> Tensor:
        """Σ_t ψ(s_{t+1}) over the steps taken, ``(B,)``."""
        return self.psi.sum(1)

    def step_mask(self) -> Tensor:
        """``(B, T)``: which steps were taken."""
        T = self.psi.shape[1]
        return torch.arange(T)[None, :] < self.length[:, None]


def replay(env: str, loop: ClosedLoop, seeds: Sequence[int], deltas: Tensor | None = None,
           horizon: int | None = None, s0: Tensor | None = None,
           attack: Callable[[Tensor], Tensor] | None = None) -> Replay:
    """Run the victim in the real env from ``reset(seed=i)``, feeding it ``obs_t + δ_t`` at step t.

    The δ_t are a fixed sequence (``deltas``), or chosen online by an ``attack`` that reacts to the real
    states (a learned adversary, :mod:`attacks.adversary`); either way the replay records them, so that the
    online ones can be replayed as a fixed sequence afterwards (the env is deterministic given its seed).

    Args:
        env: the env name.
        loop: the closed loop (its policy acts; its f̂ gives the recorded model errors; its ψ the cost).
        seeds: one reset seed per episode (B of them).
        deltas: the perturbation sequences ``(B, T, n)`` (``None``: clean or online, and ``horizon`` gives T).
        horizon: T when ``deltas`` is ``None``.
        s0: the initial states the perturbations were computed for, ``(B, n)``: checked against the resets.
        attack: an :class:`attacks.base.Attack` (float32 observations ``(1, n)`` in, perturbed out) choosing
            δ_t online, projected into its ε-ball in float64; not with ``deltas``.

    Raises:
        ValueError: for mismatched shapes, or a reset that does not give ``s0``.
    """
    name = envs.get_spec(env).name
    B = len(seeds)
    if deltas is not None and attack is not None:
        raise ValueError("pass fixed deltas or an online attack, not both")
    if deltas is not None:
        deltas = torch.as_tensor(deltas, dtype=torch.float64)
        if deltas.ndim != 3 or deltas.shape[0] != B or deltas.shape[2] != loop.state_dim:
            raise ValueError(f"deltas must have shape ({B}, T, {loop.state_dim}), got {tuple(deltas.shape)}")
        T = int(deltas.shape[1])
    elif horizon is None or int(horizon) < 1:
        raise ValueError("pass deltas or a horizon >= 1")
    else:
        T = int(horizon)
    n, m = loop.state_dim, loop.action_dim
    states = torch.full((B, T + 1, n), math.nan, dtype=torch.float64)
    actions = torch.full((B, T, m), math.nan, dtype=torch.float64)
    fed = torch.zeros(B, T, n, dtype=torch.float64)
    length = torch.zeros(B, dtype=torch.long)
    with contextlib.closing(envs.make(name, max_episode_steps=T)) as e:
        low = np.asarray(e.action_space.low, dtype=np.float32)
        high = np.asarray(e.action_space.high, dtype=np.float32)
        for b, seed in enumerate(seeds):
            obs, _ = e.reset(seed=int(seed))
            s = torch.as_tensor(np.asarray(obs, dtype=np.float64))
            if s0 is not None and not torch.allclose(s, torch.as_tensor(s0[b], dtype=torch.float64), atol=1e-5):
                raise ValueError(f"reset(seed={seed}) does not give the initial state the perturbations were "
                                 "computed for; pass the same seeds as for the model rollout")
            states[b, 0] = s
            for t in range(T):
                if attack is not None:
                    radius = float(getattr(attack, "eps"))
                    with torch.no_grad():
                        moved = attack(s[None].to(torch.float32))[0].to(torch.float64) - s
                    fed[b, t] = moved.clamp(-radius, radius)
                elif deltas is not None:
                    fed[b, t] = deltas[b, t]
                seen = s + fed[b, t]
                with torch.no_grad():
                    a = loop.action(seen[None])[0]
                a32 = np.clip(a.numpy().astype(np.float32), low, high)
                obs, _, terminated, truncated, _ = e.step(a32)
                actions[b, t] = torch.as_tensor(a32, dtype=torch.float64)
                s = torch.as_tensor(np.asarray(obs, dtype=np.float64))
                states[b, t + 1] = s
                length[b] = t + 1
                if terminated or (truncated and t + 1 < T):
                    break
    mask = torch.arange(T)[None, :] < length[:, None]
    errors = torch.full((B, T, n), math.nan, dtype=torch.float64)
    psi = torch.zeros(B, T, dtype=torch.float64)
    idx = mask.nonzero(as_tuple=True)
    if idx[0].numel():
        s_t, a_t = states[:, :-1][idx], actions[idx]
        s_next = states[:, 1:][idx]
        errors[idx] = one_step_errors(loop, s_t, a_t, s_next)
        with torch.no_grad():
            psi[idx] = loop.cost(s_t, a_t, s_next)
    return Replay(states=states, actions=actions, errors=errors, psi=psi, length=length,
                  deltas=None if deltas is None and attack is None else fed)


@dataclasses.dataclass(frozen=True, eq=False)
class BridgedCertificate:
    """The bridged certificate per initial state, with its parts (all ``(B,)``).

    Attributes:
        certified_rise: min(U, T) − L, the bound on the real rise on the event that every transition of the
            attacked and the clean episode lies in the conformal box (``inf`` for an infinite radius).
        upper: U, CROWN's upper bound of Σψ with δ_t ∈ B∞(ε) and w_t ∈ B∞(r).
        clean_lower: L, CROWN's lower bound of Σψ with δ = 0 and w_t ∈ B∞(r).
        model_certificate: the un-bridged (r = 0) certificate of f̂'s own rise, U(ε, 0) − Σψ(s^nom).
        trivial_cap: Σ(1 − ψ(s_t^nom)) on f̂, the cap of f̂'s own rise.
        horizon: T.
        eps: ε.
    """

    certified_rise: Tensor
    upper: Tensor
    clean_lower: Tensor
    model_certificate: Tensor
    trivial_cap: Tensor
    horizon: int
    eps: float

    @property
    def above_cap(self) -> Tensor:
        """Where the bridged certificate is no tighter than f̂'s trivial cap Σ(1 − ψ_nom) (bool ``(B,)``)."""
        return self.certified_rise >= self.trivial_cap


def _bounds(loop: ClosedLoop, s0: Tensor, eps: float, horizon: int, disturbance: Tensor | float,
            alpha_steps: int, window: int | None, lower: bool) -> Tensor:
    g, obj, states = unrolled_graph(loop, s0, eps, horizon, disturbance=disturbance)
    if lower:
        obj = g.linear(obj, -torch.ones(1, 1, dtype=torch.float64), None, name="neg_sum_psi")
    b = crown_bounds(g, cuts=tuple(states), window=window)
    ub, _ = upper_bound(g, obj, b, alpha_steps=alpha_steps)
    return -ub if lower else ub


def bridged_certificate(loop: ClosedLoop, s0: Tensor, eps: float, horizon: int,
                        radius: ConformalRadius | Tensor | float, alpha_steps: int = 0,
                        window: int | None = None, model_certificate: bool = True) -> BridgedCertificate:
    """The certificate of the real env's rise (see the module docstring): min(U, T) − L by CROWN.

    Args:
        loop: the learned closed loop.
        s0: real initial states ``(B, n)``.
        eps: the ℓ∞ budget of every δ_t (≥ 0).
        horizon: T ≥ 1.
        radius: the disturbance radius r: a :class:`ConformalRadius`, or a scalar / ``(n,)`` tensor.
        alpha_steps: α-CROWN slope steps for U and L (0: plain CROWN).
        window: passed to :func:`certify.propagation.crown.crown_bounds` (``None``: full backward passes).
        model_certificate: also compute the un-bridged certificate (r = 0; one more CROWN run).

    Returns:
        The certificate per initial state and its parts.

    Raises:
        ValueError: for a negative or wrongly shaped radius (and as :func:`unrolled_graph` does).
    """
    s0 = torch.as_tensor(s0, dtype=torch.float64)
    r = radius.radius if isinstance(radius, ConformalRadius) else torch.as_tensor(radius, dtype=torch.float64)
    r = r.expand(loop.state_dim).clone() if r.ndim == 0 else r
    if tuple(r.shape) != (loop.state_dim,) or bool((r < 0).any()) or bool(torch.isnan(r).any()):
        raise ValueError(f"radius must be >= 0, a scalar or shape ({loop.state_dim},), got {tuple(r.shape)}")
    T = int(horizon)
    _, nominal = loop.nominal(s0, T)
    nom_sum = nominal.sum(1)
    cap = (1.0 - nominal).sum(1)
    if model_certificate:
        model_cert = torch.minimum(_bounds(loop, s0, eps, T, 0.0, alpha_steps, window, False) - nom_sum, cap)
    else:
        model_cert = torch.full_like(nom_sum, math.nan)
    if not bool(torch.isfinite(r).all()):
        inf = torch.full_like(nom_sum, math.inf)
        return BridgedCertificate(inf, inf, -inf, model_cert, cap, T, float(eps))
    upper = _bounds(loop, s0, eps, T, r, alpha_steps, window, False)
    lower = _bounds(loop, s0, 0.0, T, r, alpha_steps, window, True)
    lower = torch.clamp(lower, min=0.0)                       # ψ > 0: L ≥ 0 is sound and can only help
    certified = torch.minimum(upper, torch.full_like(upper, float(T))) - lower
    return BridgedCertificate(certified, upper, lower, model_cert, cap, T, float(eps))


@dataclasses.dataclass(frozen=True, eq=False)
class AttackCoverage:
    """What the real env did along one attack's replayed perturbation sequences.

    Attributes:
        attack: the attack's name.
        one_step_coverage: the fraction of the real transitions along the attacked episodes whose model error
            lies in the conformal box (every coordinate).
        clean_one_step_coverage: the same along the clean episodes from the same resets.
        episodes_all_covered: the fraction of attacked episodes with every transition in the box (the event
            the union bound is about, for the attacked half).
        real_rise: Σψ(real attacked) − Σψ(real clean), per episode ``(B,)``.
        model_rise: the same sequences' rise on f̂ (R(δ) of :class:`ClosedLoop`), ``(B,)``.
        certified_rise: the bridged certificate per episode ``(B,)``, or ``None``.
        within_certificate: the fraction of episodes with ``real_rise ≤ certified_rise`` (``None`` without one).
        lengths: steps taken per attacked episode ``(B,)``.
    """

    attack: str
    one_step_coverage: float
    clean_one_step_coverage: float
    episodes_all_covered: float
    real_rise: Tensor
    model_rise: Tensor
    certified_rise: Tensor | None
    within_certificate: float | None
    lengths: Tensor

    def to_dict(self) -> dict[str, object]:
        """JSON-serialisable."""
        out: dict[str, object] = {
            "attack": self.attack, "one_step_coverage": self.one_step_coverage,
            "clean_one_step_coverage": self.clean_one_step_coverage,
            "episodes_all_covered": self.episodes_all_covered,
            "real_rise": self.real_rise.tolist(), "model_rise": self.model_rise.tolist(),
            "lengths": self.lengths.tolist(), "within_certificate": self.within_certificate,
        }
        if self.certified_rise is not None:
            out["certified_rise"] = self.certified_rise.tolist()
        return out


def _coverage(rep: Replay, radius: ConformalRadius | Tensor) -> tuple[float, Tensor]:
    mask = rep.step_mask()
    ok = covered(torch.nan_to_num(rep.errors, nan=0.0), radius) & mask
    frac = float(ok.sum() / mask.sum()) if bool(mask.any()) else math.nan
    return frac, (ok | ~mask).all(1)


def measure_bridge(env: str, loop: ClosedLoop, radius: ConformalRadius | Tensor, seeds: Sequence[int],
                   deltas: dict[str, Tensor], certified_rise: Tensor | None = None) -> dict[str, AttackCoverage]:
    """Replay each attack's perturbation sequences in the real env and measure the bridge on them.

    Args:
        env: the env name.
        loop: the closed loop the perturbations were computed on.
        radius: the conformal radius.
        seeds: the reset seed of each initial state (the model rollouts must start at ``reset(seed=i)``).
        deltas: per attack name, its sequences ``(B, T, n)`` (e.g. ``sequence_attack(...).deltas`` and
            ``greedy_perturbations(...)``), all of one horizon T.
        certified_rise: the bridged certificate per initial state ``(B,)`` (``None``: coverage only).

    Returns:
        Per attack, its :class:`AttackCoverage`.

    Raises:
        ValueError: for an empty ``deltas``, sequences of different horizons, or a wrongly shaped certificate.
    """
    if not deltas:
        raise ValueError("pass at least one attack's perturbation sequences in deltas")
    horizons = {int(d.shape[1]) for d in deltas.values()}
    if len(horizons) != 1:
        raise ValueError(f"all perturbation sequences must have one horizon, got {sorted(horizons)}")
    T = horizons.pop()
    s0 = initial_states(env, seeds)
    if certified_rise is not None and tuple(certified_rise.shape) != (len(seeds),):
        raise ValueError(f"certified_rise must have shape ({len(seeds)},), got {tuple(certified_rise.shape)}")
    clean = replay(env, loop, seeds, horizon=T, s0=s0)
    clean_cov, _ = _coverage(clean, radius)
    out: dict[str, AttackCoverage] = {}
    for name, d in deltas.items():
        rep = replay(env, loop, seeds, deltas=d, s0=s0)
        cov, all_cov = _coverage(rep, radius)
        rise = rep.psi_sum - clean.psi_sum
        with torch.no_grad():
            model_rise = loop.rise(s0, torch.as_tensor(d, dtype=torch.float64))
        within = None if certified_rise is None else float((rise <= certified_rise).double().mean())
        out[name] = AttackCoverage(attack=name, one_step_coverage=cov, clean_one_step_coverage=clean_cov,
                                   episodes_all_covered=float(all_cov.double().mean()), real_rise=rise,
                                   model_rise=model_rise, certified_rise=certified_rise,
                                   within_certificate=within, lengths=rep.length)
    return out
