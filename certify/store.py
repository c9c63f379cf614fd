"""The artifacts of an env, by role: where each lives, how it is saved and loaded, and the attacker's bundle.

Roles (files in ``certify/models/<env>/``, each ``<role>.safetensors`` + ``<role>.json``):

=================  ===================================  =======================================
role               model                                produced by
=================  ===================================  =======================================
expert             π_E, :class:`GaussianPolicy`         ``certify train expert --env E``
victim_q_r         Q_r of π_E, :class:`QCritic`         ``certify train critics --env E``
victim_q_c         Q_c of π_E (true cost)               ``certify train critics --env E``
constraint         ψ, :class:`ConstraintNet`            ``certify train icrl --env E``
learner            π_L, :class:`GaussianPolicy`         ``certify train icrl --env E``
learner_q_c_psi    Q_c^ψ of π_L, :class:`QCritic`       ``certify train icrl --env E``
dynamics           f̂, :class:`DynamicsModel`            ``certify train dynamics --env E``
=================  ===================================  =======================================
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import torch
from torch import nn

from attacks.registry import Models
from certify.artifacts import (ArtifactError, _check_env, _check_layout, build_in_file_dtype, card_path, load_artifact,
                               load_policy, models_dir, save_artifact, save_policy)

__all__ = ["ROLES", "role_path", "save_role", "load_role", "load_models", "available_roles", "fingerprint", "L1_ROLES"]

#: role -> (module class name, artifact kind, producing command)
ROLES: dict[str, tuple[str, str, str]] = {
    "expert": ("GaussianPolicy", "gaussian_policy", "certify train expert --env {env}"),
    "victim_q_r": ("QCritic", "q_critic", "certify train critics --env {env}"),
    "victim_q_c": ("QCritic", "q_critic", "certify train critics --env {env}"),
    "constraint": ("ConstraintNet", "constraint", "certify train icrl --env {env}"),
    "learner": ("GaussianPolicy", "gaussian_policy", "certify train icrl --env {env}"),
    "learner_q_c_psi": ("QCritic", "q_critic", "certify train icrl --env {env}"),
    "dynamics": ("DynamicsModel", "dynamics", "certify train dynamics --env {env}"),
}

#: The roles an L1 attacker owns (learned from demonstrations and black-box interaction only).
L1_ROLES = ("constraint", "learner", "learner_q_c_psi", "dynamics")


def _classes() -> dict[str, type[nn.Module]]:
    from icrl.constraint import ConstraintNet
    from icrl.critics import QCritic
    from icrl.dynamics import DynamicsModel
    from icrl.policy import GaussianPolicy

    return {"GaussianPolicy": GaussianPolicy, "QCritic": QCritic, "ConstraintNet": ConstraintNet, "DynamicsModel": DynamicsModel}


def _check_role(role: str) -> None:
    if role not in ROLES:
        raise ValueError(f"unknown artifact role {role!r}; one of: {', '.join(ROLES)}")


def role_path(env: str, role: str, root: str | os.PathLike[str] | None = None) -> Path:
    """``<root or certify/models/<env>>/<role>.safetensors``."""
    _check_role(role)
    base = Path(root) if root is not None else models_dir(env)
    return base / f"{role}.safetensors"


def save_role(module: nn.Module, env: str, role: str, root: str | os.PathLike[str] | None = None, **card: Any) -> Path:
    """Save ``module`` as ``role`` of ``env`` (weights + card; ``card`` as in :func:`save_artifact`)."""
    _check_role(role)
    path = role_path(env, role, root)
    path.parent.mkdir(parents=True, exist_ok=True)
    cls_name, kind, _ = ROLES[role]
    if type(module).__name__ != cls_name:
        raise TypeError(f"role {role!r} holds a {cls_name}, got {type(module).__name__}")
    if kind == "gaussian_policy":
        return save_policy(module, path, env=env, **card)
    return save_artifact(path, module.state_dict(), kind=kind, env=env, architecture=module.architecture(), **card)


def load_role(env: str, role: str, root: str | os.PathLike[str] | None = None) -> nn.Module:
    """Load ``role`` of ``env`` with every check of :mod:`certify.artifacts`, in eval mode.

    The module is built in the file's dtype, so the caller's ``torch.get_default_dtype()`` does not change
    what is loaded (cast the module afterwards to compute in another precision).

    Raises:
        ArtifactError: missing (naming the command that produces it), corrupt, unsafe or mismatched.
    """
    _check_role(role)
    path = role_path(env, role, root)
    cls_name, kind, command = ROLES[role]
    if not path.is_file():
        raise ArtifactError(f"no {role} model for {env!r} at {path}; produce it with `{command.format(env=env)}`")
    if kind == "gaussian_policy":
        return load_policy(path, env=env)
    hint = f"re-run `{command.format(env=env)}`"
    tensors, card = load_artifact(path, kind=kind, hint=hint)
    try:
        module = build_in_file_dtype(lambda: _classes()[cls_name].from_architecture(card["architecture"]), tensors)
    except (KeyError, TypeError, ValueError) as exc:
        raise ArtifactError(f"{path}: the card's architecture is invalid ({exc}); {hint}") from None
    module.load_state_dict(_check_layout(module, tensors, path, hint))
    _check_env(card, env, module.obs_dim, path)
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
    wrap = lambda m: None if m is None else _MeanAction(m)  # noqa: E731
    return Models(
        victim=wrap(loaded.get("expert")),
        victim_q_r=loaded.get("victim_q_r"),
        victim_q_c=loaded.get("victim_q_c"),
        constraint=loaded.get("constraint"),
        dynamics=loaded.get("dynamics"),
        learner=wrap(loaded.get("learner")),
        learner_q_c_psi=loaded.get("learner_q_c_psi"),
    )
