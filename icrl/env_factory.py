"""Build training/evaluation envs from one string, and find their episodic cost limit.

The trainer's config names its env by a string so that it can be saved as JSON and a killed run resumed
with the same arguments. Three kinds of names are accepted, tried in this order:

1. a short name or gymnasium id of the project's registry (``ant_velocity``, ``saferl/SafetyBallRun-v0``),
   built with :func:`envs.make`;
2. ``"package.module:Factory"``: any importable callable returning a gymnasium env (a class or a function),
   e.g. the cheap test task ``"icrl.toy_env:PointGoalEnv"``;
3. any other registered gymnasium id (``gymnasium.make``), which must report ``info["cost"]`` itself.

Every env used by the trainer must return the per-step cost in ``info["cost"]`` and end its own episodes
(terminated / truncated); :func:`make_env` does not wrap it.
"""

from __future__ import annotations

import importlib
from typing import Any

import gymnasium as gym

import envs as envs_pkg

__all__ = ["make_env", "cost_limit_of", "obs_dim_of", "canonical_env_name"]


def canonical_env_name(name: str) -> str:
    """The registry's short name for a registry env (``saferl/SafetyBallRun-v0`` → ``ball_run``), else ``name``."""
    try:
        return envs_pkg.get_spec(name).name
    except envs_pkg.UnknownEnvError:
        return name


def _in_registry(name: str) -> bool:
    try:
        envs_pkg.get_spec(name)
    except envs_pkg.UnknownEnvError:
        return False
    return True


def make_env(name: str, **kwargs: Any) -> gym.Env:
    """Build an env from a registry name, a ``"module:Factory"`` string or a gymnasium id.

    Args:
        name: See the module docstring for the three accepted forms.
        **kwargs: Constructor arguments passed to the env (e.g. ``max_episode_steps``).

    Raises:
        ValueError: if ``name`` is none of the three forms; the message lists the registry names.
    """
    if _in_registry(name):
        return envs_pkg.make(name, **kwargs)
    if ":" in name:
        module_name, _, attr = name.partition(":")
        try:
            factory = getattr(importlib.import_module(module_name), attr)
        except (ImportError, AttributeError) as exc:
            raise ValueError(
                f"cannot import env factory {name!r} ({exc}); give 'package.module:Callable' of an importable "
                "module, or a registry name"
            ) from None
        env = factory(**kwargs)
        if not isinstance(env, gym.Env):
            raise ValueError(f"env factory {name!r} returned {type(env).__name__}, not a gymnasium.Env")
        return env
    try:
        return gym.make(name, **kwargs)
    except gym.error.Error as exc:
        valid = ", ".join(envs_pkg.env_names())
        raise ValueError(
            f"unknown env {name!r} ({exc}); use a registry name ({valid}), 'package.module:Factory', or a "
            "registered gymnasium id whose steps report info['cost']"
        ) from None


def cost_limit_of(name: str, **kwargs: Any) -> float:
    """The episodic cost limit d of env ``name``.

    Registry envs take it from :data:`envs.REGISTRY`; other envs from a ``cost_limit`` attribute of the built
    env (unwrapped), if they have one.

    Raises:
        ValueError: if neither source knows it (then pass ``cost_limit`` explicitly).
    """
    if _in_registry(name):
        return float(envs_pkg.get_spec(name).cost_limit)
    env = make_env(name, **kwargs)
    try:
        limit = getattr(env.unwrapped, "cost_limit", None)
    finally:
        env.close()
    if limit is None:
        raise ValueError(f"env {name!r} is not in the registry and has no cost_limit attribute; pass cost_limit=")
    return float(limit)


def obs_dim_of(name: str, **kwargs: Any) -> int:
    """The flat observation size of env ``name`` (from the registry when possible, else by building it)."""
    if _in_registry(name):
        return int(envs_pkg.get_spec(name).obs_dim)
    env = make_env(name, **kwargs)
    try:
        shape = env.observation_space.shape
    finally:
        env.close()
    if shape is None or len(shape) != 1:
        raise ValueError(f"env {name!r} has observation shape {shape}; only flat Box observations are supported")
    return int(shape[0])
