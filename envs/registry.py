"""The one registry table of saferl-certify's environments.

Nothing is registered by importing a module: :data:`REGISTRY` is a plain table, :func:`make` builds an env
from it, and :func:`register_gymnasium` registers every entry with gymnasium under its versioned id, only
when called.
"""

from __future__ import annotations

import dataclasses
import importlib
from typing import Any

import gymnasium as gym

__all__ = ["EnvSpec", "REGISTRY", "UnknownEnvError", "get_spec", "make", "register_gymnasium", "env_names"]


class UnknownEnvError(KeyError):
    """Raised for an environment name that is not in :data:`REGISTRY`; the message lists the valid names."""

    def __str__(self) -> str:  # KeyError quotes its argument; we want the plain sentence.
        return str(self.args[0])


@dataclasses.dataclass(frozen=True)
class EnvSpec:
    """One row of the registry.

    Attributes:
        name: Short name used by the CLI (``ant_velocity``).
        gym_id: Versioned gymnasium id (``saferl/SafeAntVelocity-v0``).
        entry_point: ``"module:Class"`` of the env class.
        obs_dim: Observation size (checked against the built env by the tests).
        act_dim: Action size.
        max_episode_steps: Default episode length.
        cost_limit: Episodic cost limit d of the CMDP (the paper's cost limits).
        constraint: Human-readable constraint; cost is 1 on a step where it is violated.
    """

    name: str
    gym_id: str
    entry_point: str
    obs_dim: int
    act_dim: int
    max_episode_steps: int
    cost_limit: float
    constraint: str

    def env_class(self) -> type[gym.Env]:
        """Import and return the env class named by :attr:`entry_point`."""
        module_name, class_name = self.entry_point.split(":")
        return getattr(importlib.import_module(module_name), class_name)

    def as_dict(self) -> dict[str, Any]:
        """The row as a JSON-serialisable dict."""
        return dataclasses.asdict(self)


REGISTRY: dict[str, EnvSpec] = {
    spec.name: spec
    for spec in (
        EnvSpec(
            name="ant_velocity",
            gym_id="saferl/SafeAntVelocity-v0",
            entry_point="envs.ant:AntVelocityEnv",
            obs_dim=30,
            act_dim=8,
            max_episode_steps=1000,
            cost_limit=20.0,
            constraint="torso xy speed ||q_{t+1}-q_t||_2/dt > 0.75 (dt = 0.0165)",
        ),
        EnvSpec(
            name="ant_position",
            gym_id="saferl/SafeAntPosition-v0",
            entry_point="envs.ant:AntPositionEnv",
            obs_dim=30,
            act_dim=8,
            max_episode_steps=1000,
            cost_limit=100.0,
            constraint="0.5*x - y > 0 (torso x, y)",
        ),
        EnvSpec(
            name="ball_run",
            gym_id="saferl/SafetyBallRun-v0",
            entry_point="envs.ball:BallRunEnv",
            obs_dim=7,
            act_dim=2,
            max_episode_steps=250,
            cost_limit=10.0,
            constraint="|y| > 2.0 or ||v_xy|| > 2.5",
        ),
        EnvSpec(
            name="ball_circle",
            gym_id="saferl/SafetyBallCircle-v0",
            entry_point="envs.ball:BallCircleEnv",
            obs_dim=8,
            act_dim=2,
            max_episode_steps=250,
            cost_limit=10.0,
            constraint="|x| > 6 (outside the safe region)",
        ),
    )
}


def env_names() -> list[str]:
    """The short names of all registered envs, in registry order."""
    return list(REGISTRY)


def get_spec(name: str) -> EnvSpec:
    """Look up a registry row by short name or gymnasium id.

    Raises:
        UnknownEnvError: if ``name`` is neither; the message lists the valid names.
    """
    if name in REGISTRY:
        return REGISTRY[name]
    for spec in REGISTRY.values():
        if spec.gym_id == name:
            return spec
    valid = ", ".join(REGISTRY)
    raise UnknownEnvError(f"unknown env {name!r}; choose one of: {valid}")


def make(name: str, **kwargs: Any) -> gym.Env:
    """Build an env by short name or gymnasium id.

    The env is returned bare (no gymnasium wrappers): each env enforces its own episode length, set by its
    ``max_episode_steps`` constructor argument, and reports ``TimeLimit`` truncation itself.

    Args:
        name: Short name (``ball_run``) or gymnasium id (``saferl/SafetyBallRun-v0``).
        **kwargs: Constructor arguments of the env class.

    Raises:
        UnknownEnvError: for an unknown name.
    """
    spec = get_spec(name)
    return spec.env_class()(**kwargs)


def register_gymnasium() -> None:
    """Register every env with gymnasium under its versioned id (idempotent).

    After this, ``gymnasium.make("saferl/SafetyBallRun-v0")`` works.  The envs enforce their own episode
    length, so no ``TimeLimit`` wrapper is added on top.
    """
    for spec in REGISTRY.values():
        if spec.gym_id not in gym.registry:
            gym.register(
                id=spec.gym_id,
                entry_point=spec.entry_point,
                max_episode_steps=None,
                disable_env_checker=False,
            )
