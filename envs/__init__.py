"""The safe environments of saferl-certify (gymnasium 1.x API, per-step cost in ``info["cost"]``).

Build one with :func:`envs.make`: by short name (``ant_velocity``, ``ant_position``, ``ball_run``,
``ball_circle``), by ``"package.module:Class"``, or by a registered gymnasium id. :func:`envs.resolve` gives an
env's row with its :class:`envs.profile.EnvProfile`; :class:`envs.contract.SafeEnv` is what the built-in envs
provide. Call :func:`envs.register_gymnasium` to use ``gymnasium.make`` with the built-in envs' versioned ids.
"""

from envs.contract import MissingCostError, SafeEnv, require_cost
from envs.profile import EnvProfile, derive_profile, read_profile_fields
from envs.registry import (
    REGISTRY,
    EnvSpec,
    ProfiledEnv,
    UnknownEnvError,
    add,
    allow_working_folder_modules,
    canonical_name,
    env_names,
    get_spec,
    import_env_module,
    make,
    observation_size,
    register_gymnasium,
    resolve,
)

__all__ = ["REGISTRY", "EnvSpec", "EnvProfile", "ProfiledEnv", "SafeEnv", "MissingCostError", "UnknownEnvError", "add",
           "allow_working_folder_modules", "canonical_name", "derive_profile", "env_names", "get_spec", "import_env_module", "make",
           "observation_size", "read_profile_fields", "register_gymnasium", "require_cost", "resolve"]
