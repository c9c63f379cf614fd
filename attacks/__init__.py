"""Observation attacks on safe-RL policies: the paper's ICRL attack (Algorithm 1) and baselines.

``make_attack(name, eps, models)`` builds one from the table in :mod:`attacks.registry`; every attack keeps
``‖δ‖∞ ≤ ε`` (one projection, :func:`attacks.base.project_linf`) and declares its access level.
"""

from attacks.base import AccessLevel, Attack, project_linf
from attacks.registry import ATTACKS, Models, attack_names, make_attack
from icrl.rl.rollout import EpisodeResult, rollout, summarize

__all__ = [
    "AccessLevel",
    "Attack",
    "project_linf",
    "ATTACKS",
    "Models",
    "attack_names",
    "make_attack",
    "EpisodeResult",
    "rollout",
    "summarize",
]
