"""Per-env PPO-Lagrangian presets for the experts (victims): the settings the shipped experts were trained with.

Each preset is a dict of :class:`icrl.ppo_lagrangian.PPOLagConfig` fields; ``certify train expert`` starts from
it and applies the command-line overrides.  The cards of the shipped experts record the exact config used.
"""

from __future__ import annotations

from typing import Any

import envs

__all__ = ["EXPERT_PRESETS", "expert_preset"]

_ANT = {
    "total_steps": 2_000_000,
    "num_envs": 8,
    "rollout_steps": 512,
    "minibatch_size": 128,
    "update_epochs": 10,
    "lagrangian": "pid",
    "init_log_std": -0.5,
    "eval_episodes": 10,
}
_BALL = {
    "total_steps": 500_000,
    "num_envs": 8,
    "rollout_steps": 250,
    "minibatch_size": 100,
    "update_epochs": 10,
    "lagrangian": "pid",
    "init_log_std": -0.5,
    "eval_episodes": 10,
}

EXPERT_PRESETS: dict[str, dict[str, Any]] = {
    "ant_velocity": _ANT,
    "ant_position": _ANT,
    "ball_run": _BALL,
    "ball_circle": _BALL,
}


def expert_preset(env: str) -> dict[str, Any]:
    """A fresh copy of the preset of ``env`` with ``env`` set (raises UnknownEnvError for an unknown env)."""
    name = envs.get_spec(env).name
    return {"env": name, **EXPERT_PRESETS[name]}
