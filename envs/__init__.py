"""The four safe environments of saferl-certify (gymnasium 1.x API, per-step cost in ``info["cost"]``).

Build one with :func:`envs.make` by short name (``ant_velocity``, ``ant_position``, ``ball_run``,
``ball_circle``); call :func:`envs.register_gymnasium` to use ``gymnasium.make`` with the versioned ids.
"""

from envs.registry import REGISTRY, EnvSpec, UnknownEnvError, env_names, get_spec, make, register_gymnasium

__all__ = ["REGISTRY", "EnvSpec", "UnknownEnvError", "env_names", "get_spec", "make", "register_gymnasium"]
