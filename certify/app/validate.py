"""The rules a command-line input must satisfy, one home per rule.

Each rule is a click callback ``(ctx, param, value) -> value`` that raises :class:`click.BadParameter` with
the option's name, what is wrong and what to pass instead, or (for inputs that can only be judged together
or on disk) a function the command calls before it does any work.  ``certify`` turns every such error into
one line on stderr and exit status 2 (:mod:`certify.app.cli`).

The rules:

* seeds: integers in ``[0, MAX_SEED]`` (gymnasium refuses negative seeds; offsets are added to a seed);
* counts (episodes, env steps ``--steps``, attack iterations ``--iters``, epochs, episode lengths ``--horizon``, the
  attack's look-ahead ``--lookahead``, states): integers ≥ 1 (:func:`positive_int`);
* a certificate's horizon T (``--horizon`` of bound, budget and check): at most the env's episode length, its
  profile's ``max_episode_steps`` (:func:`check_horizons`, called once the env is resolved);
* ε: a finite number from 0 to ``envs.profile.MAX_EPS`` = 1e6 (:func:`eps_value`; above it a float32
  observation no longer holds the observation beside the perturbation); an ε list: one or more of them, comma-separated
  (:func:`eps_list`: an empty or blank list is an error, not the default grid);
* real-valued settings: finite, within their range (:func:`finite_float`); η a probability in (0, 1);
* paths: a ``--models`` folder exists (:func:`models_folder`) and every model file a command reads loads with
  all its checks (checksum, layout, env) before the work starts (:func:`preload_roles`); an ``--out`` folder
  exists as a writable folder or can be created (:func:`out_folder`), checked without creating anything;
* attack names: known, at least one (:func:`attack_methods`), and the models each needs exist
  (:func:`attack_roles`);
* a torch device (``--device``): one torch knows and this machine runs float64 on (:func:`device`).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import click

import envs
from attacks.base import check_eps
from attacks.registry import ATTACKS, ROLE_OF_FIELD, attack_names
from certify.app import store
from certify.app.pipeline import load_demonstrations
from certify.parallel import check_device
from envs.jsonfile import loads_bounded
from envs.profile import MAX_EPS

__all__ = [
    "MAX_SEED",
    "seed",
    "positive_int",
    "nonnegative_int",
    "finite_float",
    "eps_value",
    "eps_list",
    "parse_eps_list",
    "horizon_list",
    "check_horizons",
    "models_folder",
    "out_folder",
    "check_out_folder",
    "attack_methods",
    "attack_roles",
    "preload_roles",
    "require_demonstrations",
    "device",
]

#: The largest seed accepted: seeds are offset (held-out episodes use ``seed + 500 000`` and more) and must
#: stay below numpy's and gymnasium's 2³² limit.
MAX_SEED = 2**31 - 1

Callback = Callable[[click.Context | None, click.Parameter | None, Any], Any]


def _bad(message: str, param: click.Parameter | None, hint: str | None = None) -> click.BadParameter:
    return click.BadParameter(message, param=param, param_hint=hint)


def seed(_ctx: click.Context | None, param: click.Parameter | None, value: int | None) -> int | None:
    """A seed: an integer in ``[0, MAX_SEED]``."""
    if value is not None and not 0 <= value <= MAX_SEED:
        raise _bad(f"must be an integer from 0 to {MAX_SEED} (e.g. 0), got {value}", param)
    return value


def positive_int(_ctx: click.Context | None, param: click.Parameter | None, value: int | None) -> int | None:
    """A count: an integer ≥ 1 (``None``, an option's "use the default", passes)."""
    if value is not None and value < 1:
        raise _bad(f"must be an integer >= 1, got {value}", param)
    return value


def nonnegative_int(_ctx: click.Context | None, param: click.Parameter | None, value: int | None) -> int | None:
    """A count that may be zero (0 switches the feature off)."""
    if value is not None and value < 0:
        raise _bad(f"must be an integer >= 0 (0: off), got {value}", param)
    return value


def finite_float(low: float | None = None, high: float | None = None, *, low_open: bool = False,
                 high_open: bool = False, example: str | None = None) -> Callback:
    """A callback accepting a finite float in the given range (``None`` passes: the option's default).

    Args:
        low: the smallest value (``None``: unbounded).
        high: the largest value (``None``: unbounded).
        low_open: exclude ``low`` itself.
        high_open: exclude ``high`` itself.
        example: a valid value to suggest in the message.
    """
    parts = []
    if low is not None:
        parts.append(f"{'>' if low_open else '>='} {low:g}")
    if high is not None:
        parts.append(f"{'<' if high_open else '<='} {high:g}")
    wanted = "a finite number" + (" " + " and ".join(parts) if parts else "") + (f" (e.g. {example})" if example else "")

    def check(_ctx: click.Context | None, param: click.Parameter | None, value: float | None) -> float | None:
        if value is None:
            return None
        v = float(value)
        ok = math.isfinite(v)
        if ok and low is not None:
            ok = v > low if low_open else v >= low
        if ok and high is not None:
            ok = v < high if high_open else v <= high
        if not ok:
            raise _bad(f"must be {wanted}, got {value}", param)
        return v

    return check


#: ε, the ℓ∞ budget of a perturbation: at most :data:`envs.profile.MAX_EPS` (the one rule, shared with profiles).
eps_value = finite_float(0.0, MAX_EPS, example="0.05")


def parse_eps_list(text: str, param: click.Parameter | None = None, hint: str | None = None) -> tuple[float, ...]:
    """Comma-separated budgets ``"0.01,0.05"`` → ``(0.01, 0.05)``: one or more finite numbers ≥ 0.

    Raises:
        click.BadParameter: for an empty or blank list, an empty item, a non-number, NaN, inf or a negative.
    """
    items = [x.strip() for x in text.split(",")]
    if not any(items):
        raise _bad(f"needs one or more comma-separated budgets like 0.01,0.05, got {text!r}", param, hint)
    if not all(items):
        raise _bad(f"has an empty item in {text!r}; write the budgets like 0.01,0.05", param, hint)
    values = []
    for item in items:
        try:
            float(item)
        except ValueError:
            raise _bad(f"{item!r} is not a number; write the budgets like 0.01,0.05", param, hint) from None
        out_of_range = _bad(f"every budget must be a finite number from 0 to {MAX_EPS:g}, got {item}", param, hint)
        try:
            v = check_eps(item)
        except ValueError:
            raise out_of_range from None
        if v > MAX_EPS:
            raise out_of_range
        values.append(v)
    return tuple(values)


def json_object(example: str) -> Callback:
    """A callback accepting a JSON object such as ``example``: ``None`` when not given, else the dict.

    The callback raises click.BadParameter for text that is not JSON, or JSON that is not an object.
    """

    def check(_ctx: click.Context | None, param: click.Parameter | None, value: str | None) -> dict | None:
        if value is None:
            return None
        try:
            parsed = loads_bounded(value, what="the value")
        except ValueError as e:
            raise _bad(f"{e} ({value!r:.60}); write an object like '{example}'", param) from None
        if not isinstance(parsed, dict):
            raise _bad(f"must be a JSON object like '{example}', got {type(parsed).__name__}", param)
        return parsed

    return check


def eps_list(_ctx: click.Context | None, param: click.Parameter | None, value: str | None) -> tuple[float, ...] | None:
    """An ε list option: ``None`` when not given (the command's default grid), else :func:`parse_eps_list`."""
    return None if value is None else parse_eps_list(value, param)


def horizon_list(_ctx: click.Context | None, param: click.Parameter | None,
                 value: str | None) -> tuple[int, ...] | None:
    """A comma-separated list of horizons T, each an integer >= 1 (at least one); ``None`` passes (the default)."""
    if value is None:
        return None
    try:
        values = tuple(int(v) for v in str(value).split(",") if v.strip())
    except ValueError:
        values = ()
    if not values or any(v < 1 for v in values):
        raise _bad(f"must be an integer >= 1 (or a comma-separated list of them), got {value!r}; "
                   "e.g. --horizon 5,10,20", param)
    return values


def check_horizons(env: str, horizons: int | Iterable[int] | None, hint: str = "--horizon") -> None:
    """Certificate horizons T fit in an episode of ``env``: each at most its profile's ``max_episode_steps``.

    A certificate over T steps bounds the cost of an episode's first T steps; past the episode's end there are
    no steps to certify.  Called by a command once its env is resolved (the limit is the env's).

    Args:
        env: the env's short name (resolved, so :func:`envs.get_spec` finds it).
        horizons: one horizon, several, or ``None`` (the command's default, the profile's certificate_horizon,
            which the profile already keeps within an episode).
        hint: the option the horizons came from, named in the message.

    Raises:
        click.BadParameter: naming the option, the longest horizon given, the episode length and the fix.
    """
    if horizons is None:
        return
    values = (horizons,) if isinstance(horizons, int) else tuple(horizons)
    limit = envs.get_spec(env).profile.max_episode_steps
    too_long = [t for t in values if t > limit]
    if too_long:
        raise _bad(f"T = {max(too_long)} is longer than an episode of {env} ({limit} steps, its profile's "
                   f"max_episode_steps); pass a horizon of at most {limit}, e.g. --horizon {min(limit, 20)}",
                   None, hint)


def models_folder(_ctx: click.Context | None, param: click.Parameter | None, value: str | None) -> str | None:
    """``--models DIR``: an existing folder (its files are checked by :func:`preload_roles`)."""
    if value is None:
        return None
    path = Path(value)
    if not path.exists():
        raise _bad(f"folder {value!r} does not exist; pass a folder holding <role>.safetensors "
                   "(e.g. runs/<env>), or leave --models out for the shipped models", param)
    if not path.is_dir():
        raise _bad(f"{value!r} is a file, not a folder; pass the folder that holds <role>.safetensors", param)
    return value


def check_out_folder(value: str | os.PathLike[str], param: click.Parameter | None = None,
                     hint: str | None = "--out") -> Path:
    """An output folder is usable: an existing writable folder, or creatable (its nearest existing ancestor is
    a writable folder).  Nothing is created here.

    Raises:
        click.BadParameter: naming the path and the fix.
    """
    path = Path(value)
    if path.exists():
        if not path.is_dir():
            raise _bad(f"{str(path)!r} is a file; pass a folder (it is created if missing)", param, hint)
        if not os.access(path, os.W_OK | os.X_OK):
            raise _bad(f"folder {str(path)!r} is not writable; pass a folder you can write to", param, hint)
        return path
    parent = path.absolute().parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise _bad(f"cannot create {str(path)!r}: {str(parent)!r} is a file, not a folder; pass another path",
                   param, hint)
    if not os.access(parent, os.W_OK | os.X_OK):
        raise _bad(f"cannot create {str(path)!r}: folder {str(parent)!r} is not writable; pass another path",
                   param, hint)
    return path


def out_folder(_ctx: click.Context | None, param: click.Parameter | None, value: str | None) -> str | None:
    """``--out DIR``: see :func:`check_out_folder` (``None``: the command's default, checked by the command)."""
    if value is not None:
        check_out_folder(value, param)
    return value


def attack_methods(_ctx: click.Context | None, param: click.Parameter | None, value: str | None) -> tuple[str, ...] | None:
    """``--methods a,b``: one or more known attack names (``None``: all)."""
    if value is None:
        return None
    names = [m.strip() for m in value.split(",")]
    if not any(names) or not all(names):
        raise _bad(f"needs comma-separated attack names like pgd,icrl, got {value!r}", param)
    unknown = [m for m in names if m not in attack_names()]
    if unknown:
        raise _bad(f"unknown attack(s) {', '.join(unknown)}; choose from {', '.join(attack_names())}", param)
    return tuple(dict.fromkeys(names))


def attack_roles(methods: Iterable[str]) -> tuple[str, ...]:
    """The model roles (``icrl.roles.ROLES``) the attacks ``methods`` read: the victim (expert) first, as
    every attack needs it, then the others in name order."""
    roles = {ROLE_OF_FIELD[f] for m in methods for f in ATTACKS[m].needs.values()}
    return ("expert", *sorted(roles - {"expert"}))


def preload_roles(env: str, models: str | os.PathLike[str] | None, required: Iterable[str],
                  optional: Iterable[str] = ()) -> None:
    """Load every model file a command will read, with all checks, before it starts its work.

    Args:
        env: the env's short name.
        models: the ``--models`` folder (``None``: the shipped models).
        required: roles that must exist.
        optional: roles checked only if their file exists (the command uses them when present).

    Raises:
        icrl.rl.artifacts.ArtifactError: a missing required model (naming the command that produces it) or a
            corrupt, mismatched or unsafe file.
    """
    root = Path(models) if models is not None else None
    for role in dict.fromkeys(required):
        store.load_role(env, role, root)
    for role in dict.fromkeys(optional):
        if role not in required and store.role_path(env, role, root).is_file():
            store.load_role(env, role, root)


def require_demonstrations(env: str, out: str | os.PathLike[str] | None, heldout: bool = True) -> None:
    """The demonstrations a training command reads exist and load (``<out>/demos.npz``, and the held-out set).

    Raises:
        FileNotFoundError: naming `certify collect`.
        ValueError: for an unreadable file.
    """
    load_demonstrations(env, out)
    if heldout:
        load_demonstrations(env, out, heldout=True)


def device(_ctx: click.Context | None, param: click.Parameter | None, value: str | None) -> str | None:
    """A torch device this machine runs float64 on (:func:`certify.parallel.check_device`), as torch names it."""
    if value is None:
        return value
    try:
        return str(check_device(value))
    except ValueError as exc:
        raise _bad(str(exc), param) from None
