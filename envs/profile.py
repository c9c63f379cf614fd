"""An environment's profile: every fact about an env that the pipeline needs beyond the env itself.

A profile sits on the env's registry row (:class:`envs.registry.EnvSpec`) and is the one home of
- the CMDP's episodic cost limit d and the episode length T (both passed to the env's constructor by
  :func:`envs.make`),
- the ε grid that ``certify sweep``, ``bound`` and ``check`` use when no ``--eps`` is given,
- the default horizon of the closed-loop certificates (``certify bound/budget/check --horizon``),
- the attacker's prior on which observation coordinates the constraint concerns (ψ's features),
- the PPO-Lagrangian settings of the victim (``certify train expert``) and of ICRL (``certify train icrl``),
  as plain field dicts of :class:`icrl.rl.ppo_lagrangian.PPOLagConfig` and :class:`icrl.icrl.ICRLConfig`
  (``envs`` sits below ``icrl`` and does not import it; those classes validate the values).

A profile's fields can also be read from a small JSON file (:func:`read_profile_fields`), for an environment that is
not in the registry; :func:`derive_profile` fills what such a file leaves out. ``docs/environments.md``
("Profiles") documents the fields and the defaults.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import os
from collections.abc import Mapping
from pathlib import Path
from types import MappingProxyType
from typing import Any

from envs.jsonfile import read_json_object, refuse_unknown_fields

__all__ = ["EnvProfile", "derive_profile", "read_profile_fields", "DEFAULT_EPS_GRID", "DEFAULT_CERTIFICATE_HORIZON",
           "MAX_EPS", "check_eps", "check_count"]

#: ε grid of an env whose profile names none (the paper's Ant grid, in the units of the raw observation).
DEFAULT_EPS_GRID: tuple[float, ...] = (0.01, 0.02, 0.05, 0.1)
#: Closed-loop certificate horizon T of an env whose profile names none.
DEFAULT_CERTIFICATE_HORIZON: int = 20
#: The largest perturbation budget ε accepted anywhere (profiles, ``--eps``). Observations are float32, which keep
#: about 7 significant digits: a perturbation above 1e6 drowns every coordinate of an observation of scale up to
#: 0.1 (those of the built-in envs are of order 1 to 10), so such an ε measures nothing and is taken for a typo.
MAX_EPS: float = 1e6


def check_eps(value: object, what: str) -> float:
    """A perturbation budget ε: a finite real number in ``[0, MAX_EPS]``.

    Args:
        value: The budget.
        what: How the message names it (``"--eps"``, ``"eps_grid"``).

    Raises:
        ValueError: naming ``what``, the value and the rule.
    """
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(float(value))
    if not (ok and 0 <= float(value) <= MAX_EPS):  # type: ignore[arg-type]
        raise ValueError(f"{what}: every budget ε must be a finite number from 0 to {MAX_EPS:g} (in the units of the "
                         f"observation, e.g. 0.05), got {value!r}")
    return float(value)  # type: ignore[arg-type]


def check_count(value: object, what: str) -> int:
    """A count (episode length, horizon, look-ahead): an integer ≥ 1; a float such as ``20.5`` or ``20.0`` is refused.

    Raises:
        ValueError: naming ``what`` and the value.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or int(value) < 1:
        raise ValueError(f"{what} must be an integer >= 1 (a count), got {value!r}")
    return int(value)


def _frozen(mapping: Mapping[str, Any] | None, what: str) -> Mapping[str, Any]:
    if mapping is None:
        return MappingProxyType({})
    if not isinstance(mapping, Mapping):
        raise TypeError(f"{what} must be a mapping of config fields, got {type(mapping).__name__}")
    out = {}
    for key, value in mapping.items():
        if not isinstance(key, str):
            raise TypeError(f"{what} keys must be field names (str), got {key!r}")
        out[key] = _frozen(value, f"{what}[{key!r}]") if isinstance(value, Mapping) else value
    return MappingProxyType(out)


def _thawed(mapping: Mapping[str, Any]) -> dict[str, Any]:
    return {k: _thawed(v) if isinstance(v, Mapping) else (list(v) if isinstance(v, tuple) else v)
            for k, v in mapping.items()}


@dataclasses.dataclass(frozen=True)
class EnvProfile:
    """The per-env facts of the pipeline (see the module docstring), validated on construction.

    Attributes:
        cost_limit: Episodic cost limit d of the CMDP (> 0, finite).
        max_episode_steps: Episode length T of an episode (≥ 1).
        eps_grid: Perturbation budgets ε (each ≥ 0, finite, increasing) for sweeps and certificates, in the
            norm of the threat (ℓ∞ for the attacks, per ``docs/theory.md``).
        certificate_horizon: Default horizon T of the closed-loop certificates (≥ 1).
        psi_features: Observation coordinates ψ reads (``None``: the whole observation).
        icrl_lookahead: H of the ``icrl_lookahead`` attack on this env (``None``: the attack's own default),
            chosen on L1 quantities only (``bench/lookahead.py``; docs/pipeline.md, "The look-ahead attack").
        expert_preset: ``PPOLagConfig`` fields of the victim's training (``certify train expert``).
        icrl_preset: ``ICRLConfig`` fields of ICRL (``certify train icrl``), ``psi_features`` excluded (that one
            is :attr:`psi_features`).
    """

    cost_limit: float
    max_episode_steps: int
    eps_grid: tuple[float, ...] = DEFAULT_EPS_GRID
    certificate_horizon: int = DEFAULT_CERTIFICATE_HORIZON
    psi_features: tuple[int, ...] | None = None
    icrl_lookahead: int | None = None
    expert_preset: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    icrl_preset: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        limit = self.cost_limit
        if isinstance(limit, bool) or not isinstance(limit, numbers.Real) or not (math.isfinite(limit) and limit > 0):
            raise ValueError(f"cost_limit must be a positive finite episodic cost (a number, e.g. 25), got {limit!r}")
        object.__setattr__(self, "cost_limit", float(limit))
        for name in ("max_episode_steps", "certificate_horizon", "icrl_lookahead"):
            value = getattr(self, name)
            if name != "icrl_lookahead" or value is not None:
                object.__setattr__(self, name, check_count(value, name))
        if self.certificate_horizon > self.max_episode_steps:
            raise ValueError(f"certificate_horizon {self.certificate_horizon} is longer than an episode "
                             f"(max_episode_steps {self.max_episode_steps}); set it to at most that")
        if isinstance(self.eps_grid, (str, bytes)) or not isinstance(self.eps_grid, (list, tuple)):
            raise ValueError(f"eps_grid must be a list of budgets, e.g. [0.01, 0.02, 0.05, 0.1], got {self.eps_grid!r}")
        grid = tuple(check_eps(e, "eps_grid") for e in self.eps_grid)
        if not grid or list(grid) != sorted(set(grid)):
            raise ValueError(f"eps_grid must be a non-empty increasing list of finite budgets >= 0, got "
                             f"{list(self.eps_grid)!r}; e.g. [0.01, 0.02, 0.05, 0.1]")
        object.__setattr__(self, "eps_grid", grid)
        if self.psi_features is not None:
            if isinstance(self.psi_features, (str, bytes)) or not isinstance(self.psi_features, (list, tuple)):
                raise ValueError(f"psi_features must be a list of observation indices (or null), got "
                                 f"{self.psi_features!r}")
            if any(isinstance(i, bool) or not isinstance(i, numbers.Integral) for i in self.psi_features):
                raise ValueError(f"psi_features must be integer observation indices, got {list(self.psi_features)!r}")
            feats = tuple(int(i) for i in self.psi_features)
            if not feats or any(i < 0 for i in feats) or len(set(feats)) != len(feats):
                raise ValueError(f"psi_features must be distinct observation indices >= 0 (or null for all), got "
                                 f"{list(self.psi_features)!r}")
            object.__setattr__(self, "psi_features", feats)
        object.__setattr__(self, "expert_preset", _frozen(self.expert_preset, "expert_preset"))
        icrl = _frozen(self.icrl_preset, "icrl_preset")
        if "psi_features" in icrl:
            raise ValueError("icrl_preset must not set psi_features; set the profile's psi_features instead")
        object.__setattr__(self, "icrl_preset", icrl)

    @property
    def middle_eps(self) -> float:
        """The middle budget of :attr:`eps_grid` (the upper of the two middle ones for an even count)."""
        return self.eps_grid[len(self.eps_grid) // 2]

    def expert_config_fields(self) -> dict[str, Any]:
        """A fresh, mutable copy of :attr:`expert_preset`."""
        return _thawed(self.expert_preset)

    def icrl_config_fields(self) -> dict[str, Any]:
        """A fresh, mutable copy of :attr:`icrl_preset` with ``psi_features`` added."""
        return {**_thawed(self.icrl_preset), "psi_features": self.psi_features}

    def to_dict(self) -> dict[str, Any]:
        """The profile as a JSON-serialisable dict (what :meth:`from_dict` reads back)."""
        return {
            "cost_limit": self.cost_limit,
            "max_episode_steps": self.max_episode_steps,
            "eps_grid": list(self.eps_grid),
            "certificate_horizon": self.certificate_horizon,
            "psi_features": None if self.psi_features is None else list(self.psi_features),
            "icrl_lookahead": self.icrl_lookahead,
            "expert_preset": _thawed(self.expert_preset),
            "icrl_preset": _thawed(self.icrl_preset),
        }

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> EnvProfile:
        """Build a profile from a dict of its fields; unknown keys are an error that lists the known ones."""
        refuse_unknown_fields(EnvProfile, values, "unknown profile field(s)")
        return cls(**dict(values))


def read_profile_fields(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The profile fields of a JSON profile file (any subset of :class:`EnvProfile`'s fields).

    Raises:
        ValueError: if the file is not a JSON object, or names a field :class:`EnvProfile` does not have.
    """
    p = Path(path)
    values = read_json_object(p, what=f"profile {p}", fix="see docs/environments.md, 'Profiles'")
    refuse_unknown_fields(EnvProfile, values, f"profile {p} has unknown field(s)")
    return values


def derive_profile(cost_limit: float | None, max_episode_steps: int | None, obs_dim: int, act_dim: int,
                   **fields: Any) -> EnvProfile:
    """A profile for an env that is not in the registry, with defaults derived from its spaces.

    The training presets fall back to sizes that scale with the problem: hidden layers of
    ``max(64, 2·(obs_dim + act_dim))`` units (at most 256) for the victim, 8 envs, rollouts of ``min(T, 512)``
    steps per env and minibatches of one env's rollout (so they divide the batch). ``docs/environments.md`` ("Profiles") states these.

    Args:
        cost_limit: The episodic cost limit (from the user or the env's ``cost_limit`` attribute).
        max_episode_steps: The episode length (from the user, the env's ``max_episode_steps`` or its
            gymnasium ``TimeLimit``).
        obs_dim: Flat observation size.
        act_dim: Flat action size.
        **fields: Any other profile field, which overrides the derived value.

    Raises:
        ValueError: if the cost limit or the episode length is unknown, with what to pass.
    """
    if cost_limit is None:
        raise ValueError("the env has no cost_limit attribute and none was given; pass --cost-limit D or set "
                         '"cost_limit" in a --profile file')
    if max_episode_steps is None:
        raise ValueError("the env's episode length is unknown (no TimeLimit, no max_episode_steps attribute); set "
                         '"max_episode_steps" in a --profile file, or give the env a max_episode_steps attribute')
    width = int(min(256, max(64, 2 * (obs_dim + act_dim))))
    max_episode_steps = check_count(max_episode_steps, "max_episode_steps")
    rollout = int(min(max_episode_steps, 512))
    ppo = {"num_envs": 8, "rollout_steps": rollout, "minibatch_size": rollout, "update_epochs": 10,
           "lagrangian": "pid"}
    base: dict[str, Any] = {
        "cost_limit": cost_limit,
        "max_episode_steps": max_episode_steps,
        "certificate_horizon": min(DEFAULT_CERTIFICATE_HORIZON, max_episode_steps),
        "expert_preset": {**ppo, "hidden": [width, width], "total_steps": 200 * rollout * 8, "init_log_std": -0.5,
                          "eval_episodes": 10},
        "icrl_preset": {"outer_epochs": 20, "inner_epochs": 10, "learner_steps": 10 * rollout * 8 // 4,
                        "first_learner_steps": 10 * rollout * 8 // 4, "learner_episodes": 10,
                        "ppo": {**ppo, "init_log_std": -1.0, "eval_episodes": 0, "lambda_max": 100.0}},
    }
    return EnvProfile.from_dict({**base, **fields})
