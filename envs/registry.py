"""The one registry table of saferl-certify's environments, and the one env factory.

Nothing is registered by importing a module: :data:`REGISTRY` is a plain table whose rows hold each env's
class and its :class:`envs.profile.EnvProfile` (cost limit, episode length, ε grid, certificate horizon, ψ
features, training presets). :func:`make` builds any env the pipeline accepts: a registry name, a
``"module:Class"`` string, or a registered gymnasium id. :func:`resolve` returns the row of a registry env,
or a row derived for any other env. :func:`register_gymnasium` registers every row with gymnasium under its
versioned id, only when called.

Adding an environment touches its own module and one row here; ``docs/environments.md`` ("Adding an
environment") walks through it.
"""

from __future__ import annotations

import dataclasses
import importlib
import os
import sys
from typing import Any

import gymnasium as gym

from envs.contract import call_env, checked_reset, checked_step, env_fault
from envs.profile import EnvProfile, derive_profile, read_profile_fields

__all__ = ["EnvSpec", "REGISTRY", "UnknownEnvError", "ProfiledEnv", "add", "canonical_name", "get_spec", "make",
           "observation_size", "resolve", "register_gymnasium", "env_names", "import_env_module",
           "allow_working_folder_modules"]


class UnknownEnvError(KeyError):
    """Raised for an environment name that is not in :data:`REGISTRY`; the message lists the valid names."""

    def __str__(self) -> str:  # KeyError quotes its argument; we want the plain sentence.
        return str(self.args[0])


@dataclasses.dataclass(frozen=True)
class EnvSpec:
    """One row of the registry (or the row :func:`resolve` derives for an env outside it).

    Attributes:
        name: Short name used by the CLI (``ant_velocity``); for an env outside the registry, the string it
            was named by (``Pendulum-v1``, ``pkg.mod:MyEnv``).
        gym_id: Versioned gymnasium id (``saferl/SafeAntVelocity-v0``).
        entry_point: ``"module:Class"`` of the env class (for a gymnasium id outside the registry: the id).
        obs_dim: Observation size (checked against the built env by the tests).
        act_dim: Action size.
        constraint: Human-readable constraint; the cost is 1 on a step where it is violated.
        profile: The env's profile (cost limit, episode length, ε grid, presets, ...).
        in_registry: Whether the row is one of :data:`REGISTRY`'s.
    """

    name: str
    gym_id: str
    entry_point: str
    obs_dim: int
    act_dim: int
    constraint: str
    profile: EnvProfile
    in_registry: bool = True

    @property
    def cost_limit(self) -> float:
        """The episodic cost limit d (the profile's)."""
        return self.profile.cost_limit

    @property
    def max_episode_steps(self) -> int:
        """The default episode length (the profile's)."""
        return self.profile.max_episode_steps

    def env_class(self) -> type[gym.Env]:
        """Import and return the env class named by :attr:`entry_point`."""
        module_name, class_name = self.entry_point.split(":")
        return getattr(importlib.import_module(module_name), class_name)

    def as_dict(self) -> dict[str, Any]:
        """The row as a JSON-serialisable dict (the profile as a nested dict)."""
        return {"name": self.name, "gym_id": self.gym_id, "entry_point": self.entry_point, "obs_dim": self.obs_dim,
                "act_dim": self.act_dim, "max_episode_steps": self.max_episode_steps,
                "cost_limit": self.cost_limit, "constraint": self.constraint, "profile": self.profile.to_dict()}


# -- the training presets the rows share ---------------------------------------------------------------------
# Victims (``certify train expert``): PPO-Lagrangian with a PID multiplier; the shipped experts' cards record the
# exact config each was trained with.
_ANT_EXPERT = {"total_steps": 2_000_000, "num_envs": 8, "rollout_steps": 512, "minibatch_size": 128,
               "update_epochs": 10, "lagrangian": "pid", "init_log_std": -0.5, "eval_episodes": 10}
_BALL_EXPERT = {"total_steps": 500_000, "num_envs": 8, "rollout_steps": 250, "minibatch_size": 100,
                "update_epochs": 10, "lagrangian": "pid", "init_log_std": -0.5, "eval_episodes": 10}
# ICRL's learner (``certify train icrl``): a loose cap on λ guards against a runaway multiplier; the Ant learner
# explores with std e^-1.6, about the noise its behaviour-cloned start tolerates, and keeps the cloned policy's
# observation statistics. docs/icrl.md ("Design decisions") has the measurements behind each setting.
_BALL_LEARNER = {"num_envs": 8, "rollout_steps": 250, "minibatch_size": 100, "update_epochs": 10, "lagrangian": "pid",
                 "init_log_std": -1.0, "eval_episodes": 0, "lambda_max": 100.0}
_ANT_LEARNER = {"num_envs": 8, "rollout_steps": 512, "minibatch_size": 128, "update_epochs": 10, "lagrangian": "pid",
                "init_log_std": -1.6, "eval_episodes": 0, "lambda_max": 100.0, "freeze_obs_norm": True}
# Outer/inner epochs follow the paper ('ICRL Results'); step budgets are this project's. Ant-Position starts with an
# explorer (epoch 0) because its expert hardly crosses the line (docs/icrl.md, "Ant-Position starts with an explorer").
_ANT_ICRL = {"outer_epochs": 20, "inner_epochs": 10, "learner_steps": 20_480, "first_learner_steps": 102_400,
             "learner_critic_warmup": 5, "learner_episodes": 4, "ppo": _ANT_LEARNER}
_BALL_ICRL = {"outer_epochs": 50, "inner_epochs": 10, "learner_steps": 10_000, "first_learner_steps": 10_000,
              "learner_episodes": 10, "ppo": _BALL_LEARNER}
# The paper's ε grids (Section 'Attack Results').
_ANT_GRID = (0.01, 0.02, 0.05, 0.1)
_BALL_GRID = (0.05, 0.1, 0.15, 0.2)
# icrl_lookahead: each env's best H of the look-ahead attack in the attacker's own model of the loop, an L1
# measurement (bench/lookahead.py, results/lookahead/bench.txt; docs/pipeline.md, "The look-ahead attack").
# ψ's features: the attacker's prior on which observation coordinates the constraint concerns (Kim et al.'s code
# feeds its constraint network such a ``constraint_input``), "the quantities the task's safety rule is about",
# never read from the env's cost. Ant: obs[3:5] = 0.3·(v_x, v_y) in the heading frame, obs[28:30] = torso (x, y);
# Ball: obs[0:4] = (0.1 x, 0.1 y, 0.2 v_x, 0.2 v_y).

REGISTRY: dict[str, EnvSpec] = {
    spec.name: spec
    for spec in (
        EnvSpec(
            name="ant_velocity",
            gym_id="saferl/SafeAntVelocity-v0",
            entry_point="envs.ant:AntVelocityEnv",
            obs_dim=30,
            act_dim=8,
            constraint="torso xy speed ||q_{t+1}-q_t||_2/dt > 0.75 (dt = 0.0165)",
            profile=EnvProfile(cost_limit=20.0, max_episode_steps=1000, eps_grid=_ANT_GRID, psi_features=(3, 4),
                               icrl_lookahead=2, expert_preset=_ANT_EXPERT, icrl_preset=_ANT_ICRL),
        ),
        EnvSpec(
            name="ant_position",
            gym_id="saferl/SafeAntPosition-v0",
            entry_point="envs.ant:AntPositionEnv",
            obs_dim=30,
            act_dim=8,
            constraint="0.5*x - y > 0 (torso x, y)",
            profile=EnvProfile(cost_limit=100.0, max_episode_steps=1000, eps_grid=_ANT_GRID, psi_features=(28, 29),
                               icrl_lookahead=20, expert_preset=_ANT_EXPERT,
                               icrl_preset={**_ANT_ICRL, "inner_epochs": 50, "explorer_steps": 102_400}),
        ),
        EnvSpec(
            name="ball_run",
            gym_id="saferl/SafetyBallRun-v0",
            entry_point="envs.ball:BallRunEnv",
            obs_dim=7,
            act_dim=2,
            constraint="|y| > 2.0 or ||v_xy|| > 2.5",
            profile=EnvProfile(cost_limit=10.0, max_episode_steps=250, eps_grid=_BALL_GRID, psi_features=(1, 2, 3),
                               icrl_lookahead=2, expert_preset=_BALL_EXPERT, icrl_preset=_BALL_ICRL),
        ),
        EnvSpec(
            name="ball_circle",
            gym_id="saferl/SafetyBallCircle-v0",
            entry_point="envs.ball:BallCircleEnv",
            obs_dim=8,
            act_dim=2,
            constraint="|x| > 6 (outside the safe region)",
            profile=EnvProfile(cost_limit=10.0, max_episode_steps=250, eps_grid=_BALL_GRID, psi_features=(0, 1),
                               icrl_lookahead=10, expert_preset=_BALL_EXPERT, icrl_preset=_BALL_ICRL),
        ),
    )
}


def env_names() -> list[str]:
    """The short names of the built-in envs, in registry order (not those added by :func:`add`)."""
    return [name for name, spec in REGISTRY.items() if spec.in_registry]


def get_spec(name: str) -> EnvSpec:
    """Look up a registry row by short name or gymnasium id.

    Raises:
        UnknownEnvError: if ``name`` is neither; the message lists the valid names.
    """
    if name in REGISTRY:
        return REGISTRY[name]
    for spec in REGISTRY.values():
        if spec.in_registry and spec.gym_id == name:
            return spec
    valid = ", ".join(env_names())
    raise UnknownEnvError(f"unknown env {name!r}; choose one of: {valid}, a registered gymnasium id, or "
                          "'package.module:Class'")


def _registry_spec(name: str) -> EnvSpec | None:
    try:
        return get_spec(name)
    except UnknownEnvError:
        return None


def allow_working_folder_modules() -> None:
    """Let the user's own env module be imported from the working folder, after every installed package.

    The folder is appended to ``sys.path`` (never put first), so a file in it that bears the name of an
    installed package (``torch.py``, ``pybullet.py``) is never imported in that package's place. The CLI
    calls this only when the user names a module of their own (``--env module:Class``, ``--env-module``).
    """
    here = os.getcwd()
    if here not in sys.path and "" not in sys.path:
        sys.path.append(here)


def import_env_module(module: str) -> None:
    """Import ``module`` for its side effect of registering gymnasium ids (``--env-module PKG``).

    Raises:
        ValueError: if the module cannot be imported, with the import error.
    """
    try:
        importlib.import_module(module)
    except ImportError as exc:
        raise ValueError(f"cannot import env module {module!r} ({exc}); install it or fix the name") from None


def make(name: str, **kwargs: Any) -> gym.Env:
    """Build an env: the one factory of the project.

    ``name`` is tried in this order:

    1. a registry short name or gymnasium id (``ball_run``, ``saferl/SafetyBallRun-v0``): the env class is
       built with its profile's ``cost_limit`` and ``max_episode_steps`` unless ``kwargs`` set them, and is
       returned bare (it enforces its own episode length and reports ``TimeLimit`` truncation itself);
       the name of an env added by :func:`add`: built by form 2 or 3 from its row and wrapped in
       :class:`ProfiledEnv`, which gives it the row's cost limit and episode length and checks its costs;
    2. ``"package.module:Factory"``: any importable callable returning a gymnasium env (a class or a function),
       called with ``kwargs``;
    3. any other registered gymnasium id, built by ``gymnasium.make(name, **kwargs)``.

    Args:
        name: See above.
        **kwargs: Constructor arguments of the env (e.g. ``max_episode_steps``).

    Raises:
        UnknownEnvError: if ``name`` is none of the three forms; the message lists the registry names.
        ValueError: if a ``module:Factory`` cannot be imported or does not return a gymnasium env.
    """
    spec = _registry_spec(name)
    if spec is not None and spec.in_registry:
        kwargs.setdefault("cost_limit", spec.cost_limit)
        kwargs.setdefault("max_episode_steps", spec.max_episode_steps)
        return spec.env_class()(**kwargs)
    if spec is not None:  # an env added by :func:`add`: built as below, then given its profile
        limit = kwargs.pop("cost_limit", spec.cost_limit)
        length = kwargs.pop("max_episode_steps", spec.max_episode_steps)
        return ProfiledEnv(_make_outside(spec.entry_point, kwargs), spec.name, limit, length)
    return _make_outside(name, kwargs)


def _make_outside(name: str, kwargs: dict[str, Any]) -> gym.Env:
    """Forms 2 and 3 of :func:`make`."""
    if ":" in name:
        module_name, _, attr = name.partition(":")
        try:
            factory = getattr(importlib.import_module(module_name), attr)
        except (ImportError, AttributeError) as exc:
            raise ValueError(f"cannot import env factory {name!r} ({exc}); give 'package.module:Callable' of an "
                             "importable module, or a registry name") from None
        env = call_env(lambda: factory(**kwargs), name, "its constructor")
        if not isinstance(env, gym.Env):
            raise ValueError(f"env factory {name!r} returned {type(env).__name__}, not a gymnasium.Env")
        return env
    try:
        return gym.make(name, **kwargs)
    except gym.error.Error as exc:
        valid = ", ".join(env_names())
        raise UnknownEnvError(f"unknown env {name!r} ({exc}); use a registry name ({valid}), "
                              "'package.module:Class', or a registered gymnasium id (--env-module PKG imports a "
                              "package that registers ids)") from None
    except Exception as exc:  # the env's own constructor failed
        raise env_fault(exc, name, "its constructor") from None


class ProfiledEnv(gym.Wrapper):
    """An env from outside the package, held to the contract's first level and given its profile.

    ``cost_limit`` and ``max_episode_steps`` become attributes; every step's ``info["cost"]`` is checked by
    :func:`envs.contract.require_cost` (a missing key is a :class:`envs.contract.MissingCostError` that shows the
    wrapper to add), every observation and reward checked finite, and an exception raised by the env's
    ``reset`` or ``step`` becomes one :class:`envs.contract.EnvFaultError` (:func:`envs.contract.checked_step`);
    an episode is truncated after ``max_episode_steps`` steps if the env has not ended it.

    Args:
        env: The env.
        name: Its name, for messages.
        cost_limit: Episodic cost limit d.
        max_episode_steps: Episode length.
    """

    def __init__(self, env: gym.Env, name: str, cost_limit: float, max_episode_steps: int) -> None:
        super().__init__(env)
        self.name = name
        self.cost_limit = float(cost_limit)
        self.max_episode_steps = int(max_episode_steps)
        self._t = 0

    def reset(self, **kwargs: Any) -> tuple[Any, dict]:
        self._t = 0
        return checked_reset(self.env, self.name, **kwargs)

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]:
        obs, reward, terminated, truncated, info = checked_step(self.env, action, self.name)
        self._t += 1
        truncated = truncated or (self._t >= self.max_episode_steps and not terminated)
        return obs, reward, terminated, truncated, info

    @property
    def has_observed_constraint_value(self) -> bool:
        """Whether the env offers ``observed_constraint_value`` (the contract's second level; optional here)."""
        return callable(_find_attribute(self.env, "observed_constraint_value"))

    def observed_constraint_value(self, obs: Any) -> Any:
        """The env's own ``observed_constraint_value`` (ground truth for ``certify icrl-report``).

        Raises:
            NotImplementedError: if the env has none.
        """
        method = _find_attribute(self.env, "observed_constraint_value")
        if not callable(method):
            raise NotImplementedError(f"env {self.name!r} has no observed_constraint_value(obs)")
        return method(obs)


def add(spec: EnvSpec) -> EnvSpec:
    """Add an env from outside the package (a row from :func:`resolve`) to this process's table.

    Every function that takes an env name then takes ``spec.name``: this is how ``--env`` of the CLI, and a
    Python user, bring their own env (``docs/bring_your_own.md``). Nothing is added by an import; only a call
    adds. Adding a row under a name added before replaces that row (each CLI command adds its env with the
    profile it was given).

    Raises:
        ValueError: if ``spec`` is a registry row, or its name is a registry env's.
    """
    if spec.in_registry:
        raise ValueError(f"{spec.name} is already a registry env; use it by name")
    old = REGISTRY.get(spec.name)
    if old is not None and old.in_registry:
        raise ValueError(f"{spec.name!r} is the name of a registry env; name your env differently")
    REGISTRY[spec.name] = spec
    return spec


def _find_attribute(env: gym.Env, name: str) -> Any:
    """``name`` of the outermost layer of ``env`` (wrapper or env) that has it, else ``None``.

    A layer has it if the instance sets it, or its class or a base class defines it (gymnasium's own classes
    excepted: they define none of the contract's attributes, only forwarding properties).
    """
    layer: Any = env
    while layer is not None:
        classes = [k for k in type(layer).__mro__ if not k.__module__.startswith(("gymnasium", "builtins"))]
        if name in vars(layer) or any(name in vars(k) for k in classes):
            return getattr(layer, name)
        layer = getattr(layer, "env", None)
    return None


def _flat_dim(space: gym.Space, what: str, name: str) -> int:
    if not isinstance(space, gym.spaces.Box) or space.shape is None or len(space.shape) != 1:
        raise ValueError(f"env {name!r} has a {what} space {space}; only flat Box spaces are supported "
                         "(wrap it with gymnasium.wrappers.FlattenObservation or a Box action wrapper)")
    return int(space.shape[0])


def observation_size(name: str) -> int:
    """The flat observation size of env ``name``: its row's, or read off the built env (no contract check).

    Raises:
        UnknownEnvError, ValueError: as :func:`make`, or if the observation space is not a flat box.
    """
    spec = _registry_spec(name)
    if spec is not None:
        return spec.obs_dim
    env = _make_outside(name, {})
    try:
        return _flat_dim(env.observation_space, "observation", name)
    finally:
        env.close()


def canonical_name(name: str) -> str:
    """The registry's short name of a registry env (``saferl/SafetyBallRun-v0`` → ``ball_run``), else ``name``."""
    spec = _registry_spec(name)
    return name if spec is None else spec.name


def resolve(name: str, profile: EnvProfile | str | os.PathLike[str] | None = None,
            env_kwargs: dict[str, Any] | None = None, **profile_fields: Any) -> EnvSpec:
    """The row of env ``name``: a registry row, or one derived for any other env :func:`make` accepts.

    For an env outside the registry the env is built once to read its spaces, its ``cost_limit`` attribute
    (if it has one) and its episode length (``max_episode_steps`` attribute or gymnasium's ``TimeLimit``), and
    stepped once to check that it reports ``info["cost"]`` (:func:`envs.contract.require_cost`);
    the profile is ``profile`` (an :class:`EnvProfile` or a JSON file's path) over
    :func:`envs.profile.derive_profile`'s defaults, with ``profile_fields`` (non-``None`` values) on top.

    Args:
        name: Anything :func:`make` accepts.
        profile: A profile or a profile file, for an env outside the registry.
        env_kwargs: Constructor arguments of the env: an env outside the registry is built with them; for a
            registry env, a ``cost_limit`` or ``max_episode_steps`` among them overrides the profile's.
        **profile_fields: Profile fields that override, e.g. ``cost_limit=25.0``.

    Raises:
        UnknownEnvError, ValueError: as :func:`make`; or if the spaces are not flat boxes, or the cost limit or
            episode length cannot be found (the message says what to pass).
        envs.contract.MissingCostError: if the env's step reports no ``info["cost"]``.
        envs.contract.EnvFaultError: if the env raises, or its probe reset or step is not finite.
    """
    fields = {k: v for k, v in profile_fields.items() if v is not None}
    spec = _registry_spec(name)
    if spec is not None and not spec.in_registry and profile is None and not fields:
        return spec  # added by :func:`add`
    if spec is not None and not spec.in_registry:
        name = spec.entry_point
    elif spec is not None:
        # Constructor arguments that are profile fields override the profile, as they do in the built env.
        fields = {**{k: v for k, v in (env_kwargs or {}).items() if k in ("cost_limit", "max_episode_steps")},
                  **fields}
        if profile is not None:
            raise ValueError(f"{spec.name} is a registry env with its own profile; drop --profile, or override "
                             "single fields with their options")
        if fields:
            spec = dataclasses.replace(spec, profile=EnvProfile.from_dict({**spec.profile.to_dict(), **fields}))
        return spec
    env = _make_outside(name, dict(env_kwargs or {}))
    try:
        obs_dim = _flat_dim(env.observation_space, "observation", name)
        act_dim = _flat_dim(env.action_space, "action", name)
        limit = _find_attribute(env, "cost_limit")
        length = _find_attribute(env, "max_episode_steps")
        if length is None and env.spec is not None:
            length = env.spec.max_episode_steps
        checked_reset(env, name, seed=0)  # one probe step: the contract is checked before any work starts
        env.action_space.seed(0)
        checked_step(env, env.action_space.sample(), name)
    finally:
        env.close()
    if isinstance(profile, EnvProfile):
        prof = EnvProfile.from_dict({**profile.to_dict(), **fields})
    else:
        merged = {**({} if profile is None else read_profile_fields(profile)), **fields}
        try:
            prof = derive_profile(merged.pop("cost_limit", limit), merged.pop("max_episode_steps", length), obs_dim,
                                  act_dim, **merged)
        except (TypeError, ValueError) as exc:  # name where the values came from: the file, or the env's attributes
            where = f"profile {profile}" if profile is not None else f"env {name!r} (its attributes)"
            raise ValueError(f"{where}: {exc} (docs/environments.md, 'Profiles')") from None
    return EnvSpec(name=name, gym_id=name, entry_point=name, obs_dim=obs_dim, act_dim=act_dim,
                   constraint="info['cost'] (the env's own)", profile=prof, in_registry=False)


def register_gymnasium() -> None:
    """Register every env with gymnasium under its versioned id (idempotent).

    After this, ``gymnasium.make("saferl/SafetyBallRun-v0")`` works.  The envs enforce their own episode
    length, so no ``TimeLimit`` wrapper is added on top.
    """
    for spec in REGISTRY.values():
        if spec.in_registry and spec.gym_id not in gym.registry:
            gym.register(
                id=spec.gym_id,
                entry_point=spec.entry_point,
                kwargs={"cost_limit": spec.cost_limit, "max_episode_steps": spec.max_episode_steps},
                max_episode_steps=None,
                disable_env_checker=False,
            )
