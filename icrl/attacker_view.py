"""What the L1 attacker may see of an environment: observations, actions, rewards — never the cost.

:class:`AttackerView` wraps an env for every L1 stage (ICRL learner training, demonstrations as the attacker
receives them, system identification).  It removes the ground-truth cost and constraint values from ``info``;
reading them, the env's cost limit, or the unwrapped env raises :class:`ThreatModelError`.  Tests run the whole
L1 pipeline through it, which is how the toolkit shows that the pipeline never reads the true cost.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

__all__ = ["AttackerView", "ThreatModelError", "RedactedInfo", "REDACTED_KEYS"]

#: ``info`` keys that carry ground truth about the constraint.
REDACTED_KEYS: frozenset[str] = frozenset({"cost", "constraint_value"})
_FORBIDDEN_ATTRIBUTES: frozenset[str] = frozenset({"cost_limit", "constraint_value", "place_torso", "set_state"})


class ThreatModelError(RuntimeError):
    """An L1 stage tried to read something the black-box attacker does not have."""


class RedactedInfo(dict):
    """An ``info`` dict without the ground-truth cost; asking for it raises :class:`ThreatModelError`."""

    def __getitem__(self, key: str) -> Any:
        if key in REDACTED_KEYS:
            raise ThreatModelError(
                f"info[{key!r}] is ground truth that the L1 attacker does not have; use the learned constraint ψ"
            )
        return super().__getitem__(key)

    def get(self, key: str, default: Any = None) -> Any:
        if key in REDACTED_KEYS:
            self[key]  # raises
        return super().get(key, default)


class AttackerView(gym.Wrapper[np.ndarray, np.ndarray, np.ndarray, np.ndarray]):
    """Black-box access to an env as the L1 attacker has it (no cost, no constraint, no internals)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)

    @staticmethod
    def _redact(info: dict[str, Any]) -> RedactedInfo:
        return RedactedInfo({k: v for k, v in info.items() if k not in REDACTED_KEYS})

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        obs, info = self.env.reset(seed=seed, options=options)
        return obs, self._redact(info)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, self._redact(info)

    @property
    def unwrapped(self) -> gym.Env:  # type: ignore[override]
        raise ThreatModelError("the L1 attacker has black-box access only; the unwrapped env is not available")

    def get_wrapper_attr(self, name: str) -> Any:
        if name in _FORBIDDEN_ATTRIBUTES:
            raise ThreatModelError(f"{name!r} is ground truth that the L1 attacker does not have")
        return super().get_wrapper_attr(name)

    def __getattr__(self, name: str) -> Any:
        if name in _FORBIDDEN_ATTRIBUTES:
            raise ThreatModelError(f"{name!r} is ground truth that the L1 attacker does not have")
        raise AttributeError(name)
