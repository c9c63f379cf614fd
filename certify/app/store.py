"""The artifacts of an env, by role: where each lives, how it is saved and loaded, and the attacker's bundle.

Shipped artifacts (package data) live in ``certify/models/<env>/`` (:func:`models_dir`), one file pair
``<role>.safetensors`` + ``<role>.json`` per role of the one roles table, :data:`icrl.roles.ROLES` (which
names each role's network and the command producing it); the file format and its checks are
:mod:`icrl.rl.artifacts`.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import torch
from torch import nn

import envs
from attacks.registry import ROLE_OF_FIELD, Models
from icrl.rl.artifacts import (ArtifactError, atomic_write_bytes, atomic_write_json, build_in_file_dtype, card_path,
                            check_env, check_layout, load_artifact, load_policy, retrain_hint, save_artifact,
                            save_policy, weights_path)
from icrl.rl.policy import GaussianPolicy
from icrl.roles import L1_ROLES, MODULE_CLASSES, ROLES, check_role

__all__ = ["ROLES", "role_path", "save_role", "load_role", "load_models", "available_roles", "fingerprint", "L1_ROLES",
           "models_dir", "shipped_policy_path", "load_shipped_policy", "ship_artifact"]

_MODELS_ROOT = Path(__file__).resolve().parents[1] / "models"


# -- locations ----------------------------------------------------------------------------------------------
def models_dir(env: str, create: bool = False) -> Path:
    """The directory of shipped artifacts of ``env``: ``certify/models/<env>/`` inside the package.

    Args:
        env: Registry short name or gymnasium id (normalised to the short name).
        create: Create the directory if missing.

    Raises:
        envs.UnknownEnvError: for an env that is not in the registry.
    """
    path = _MODELS_ROOT / envs.get_spec(env).name
    if create:
        path.mkdir(parents=True, exist_ok=True)
    return path


def shipped_policy_path(env: str) -> Path:
    """Where the shipped expert (victim) policy of ``env`` lives: ``certify/models/<env>/expert.safetensors``."""
    return models_dir(env) / "expert.safetensors"


def load_shipped_policy(env: str) -> GaussianPolicy:
    """Load the expert policy shipped for ``env`` (``certify/models/<env>/expert.safetensors``).

    Raises:
        ArtifactError: no shipped expert, or one that fails :func:`icrl.rl.artifacts.load_policy`'s checks.
    """
    path = shipped_policy_path(env)
    if not path.is_file():
        name = models_dir(env).name
        raise ArtifactError(f"no shipped expert for {name!r} at {path}; {retrain_hint(name)}")
    return load_policy(path, env=env)


def ship_artifact(
    src: str | os.PathLike[str], env: str, name: str = "expert", *, dest_dir: str | os.PathLike[str] | None = None
) -> Path:
    """Copy a checked artifact (weights + card) into the shipped models directory under a new stem.

    The bytes of the weights are copied unchanged (so the card's SHA-256 stays valid); the card gets the new
    ``weights_file`` name and a ``shipped_from`` field. Typical use after training an expert::

        ship_artifact("runs/expert_ant_velocity/policy.safetensors", "ant_velocity")   # → expert.*
        ship_artifact("runs/expert_ant_velocity/critics.safetensors", "ant_velocity", "expert_critics")

    Args:
        src: The artifact's weights file (or its card / stem / run directory holding ``policy.safetensors``).
        env: The env whose models directory receives it (must be the card's env).
        name: Destination stem.
        dest_dir: Destination directory (default :func:`models_dir` of ``env``).

    Returns:
        The destination weights path.

    Raises:
        ArtifactError: if the source fails :func:`icrl.rl.artifacts.load_artifact`'s checks or belongs to another env.
    """
    weights = weights_path(src, "policy")
    tensors, card = load_artifact(weights)
    del tensors
    target_env = envs.canonical_name(env)
    if envs.canonical_name(str(card["env"])) != target_env:
        raise ArtifactError(f"{weights} belongs to env {card['env']!r}, not {target_env!r}; ship it under its own env")
    out_dir = Path(dest_dir) if dest_dir is not None else models_dir(target_env, create=True)
    dest = out_dir / f"{name}.safetensors"
    atomic_write_bytes(dest, weights.read_bytes())
    card = dict(card, weights_file=dest.name, shipped_from=str(weights))
    atomic_write_json(card_path(dest), card)
    load_artifact(dest)  # re-check the copy
    return dest


# -- roles --------------------------------------------------------------------------------------------------

def role_path(env: str, role: str, root: str | os.PathLike[str] | None = None) -> Path:
    """``<root or certify/models/<env>>/<role>.safetensors``."""
    check_role(role)
    base = Path(root) if root is not None else models_dir(env)
    return base / f"{role}.safetensors"


def save_role(module: nn.Module, env: str, role: str, root: str | os.PathLike[str] | None = None, **card: Any) -> Path:
    """Save ``module`` as ``role`` of ``env`` (weights + card; ``card`` as in :func:`save_artifact`)."""
    check_role(role)
    path = role_path(env, role, root)
    path.parent.mkdir(parents=True, exist_ok=True)
    cls_name, kind, _ = ROLES[role]
    if type(module).__name__ != cls_name:
        raise TypeError(f"role {role!r} holds a {cls_name}, got {type(module).__name__}")
    if kind == "gaussian_policy":
        return save_policy(module, path, env=env, **card)
    return save_artifact(path, module.state_dict(), kind=kind, env=env, architecture=module.architecture(), **card)


def load_role(env: str, role: str, root: str | os.PathLike[str] | None = None) -> nn.Module:
    """Load ``role`` of ``env`` with every check of :mod:`icrl.rl.artifacts`, in eval mode.

    The module is built in the file's dtype, so the caller's ``torch.get_default_dtype()`` does not change
    what is loaded (cast the module afterwards to compute in another precision).

    Raises:
        ArtifactError: missing (naming the command that produces it), corrupt, unsafe or mismatched.
    """
    check_role(role)
    path = role_path(env, role, root)
    cls_name, kind, command = ROLES[role]
    if not path.is_file():
        raise ArtifactError(f"no {role} model for {env!r} at {path}; produce it with `{command.format(env=env)}`")
    hint = f"re-run `{command.format(env=env)}`"
    if kind == "gaussian_policy":
        return load_policy(path, env=env, hint=hint)
    tensors, card = load_artifact(path, kind=kind, hint=hint)
    try:
        module = build_in_file_dtype(lambda: MODULE_CLASSES[cls_name].from_architecture(card["architecture"]), tensors)
    except (KeyError, TypeError, ValueError) as exc:
        raise ArtifactError(f"{path}: the card's architecture is invalid ({exc}); {hint}") from None
    module.load_state_dict(check_layout(module, tensors, path, hint))
    check_env(card, env, module.obs_dim, path, hint)
    return module.eval()


def available_roles(env: str, root: str | os.PathLike[str] | None = None) -> list[str]:
    """The roles of ``env`` that exist on disk."""
    return [r for r in ROLES if role_path(env, r, root).is_file()]


def fingerprint(env: str, root: str | os.PathLike[str] | None = None) -> dict[str, str]:
    """The SHA-256 of every role of ``env`` on disk, from its card: what identifies the models a result used."""
    return {r: str(json.loads(card_path(role_path(env, r, root)).read_text())["sha256"])
            for r in available_roles(env, root)}


class _MeanAction(nn.Module):
    """A policy's pre-clip mean action, the form attacks differentiate through."""

    def __init__(self, policy: nn.Module) -> None:
        super().__init__()
        self.policy = policy

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.policy.mean_action(obs)


def load_models(env: str, root: str | os.PathLike[str] | None = None, roles: tuple[str, ...] | None = None) -> Models:
    """The :class:`attacks.Models` bundle of ``env`` from whatever roles exist (or exactly ``roles``).

    Policies are wrapped to give their pre-clip mean action (the rollout clips to the action space).
    """
    wanted = roles if roles is not None else tuple(available_roles(env, root))
    loaded = {r: load_role(env, r, root) for r in wanted}

    def field(name: str) -> nn.Module | None:
        module = loaded.get(ROLE_OF_FIELD[name])
        return _MeanAction(module) if isinstance(module, GaussianPolicy) else module

    return Models(**{name: field(name) for name in ROLE_OF_FIELD})
