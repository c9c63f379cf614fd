"""The one table of model roles: which network each role is, its artifact kind, and the command producing it.

Every role is one file pair ``<role>.safetensors`` + ``<role>.json`` in an env's models folder
(:mod:`certify.app.store` reads and writes them); the attacks' "which command produces this model" messages
(:data:`attacks.registry.PRODUCED_BY`) are derived from this table too, so the two cannot disagree.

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
adversary_icrl     learned L1 adversary (reward ψ)      ``certify train adversary --env E --method adversary_icrl``
adversary_icrl_reward  learned L1 adversary (ψ + task reward)  ``certify train adversary --env E --method adversary_icrl_reward``
adversary_gt       learned GT adversary (true cost)     ``certify train adversary --env E --method adversary_gt``
=================  ===================================  =======================================
"""

from __future__ import annotations

from typing import NamedTuple

from torch import nn

from icrl.constraint import ConstraintNet
from icrl.rl.critics import QCritic
from icrl.dynamics import DynamicsModel
from icrl.rl.policy import AdversaryPolicy, GaussianPolicy

__all__ = ["Role", "ROLES", "L1_ROLES", "MODULE_CLASSES", "check_role", "produced_by"]


class Role(NamedTuple):
    """One row of :data:`ROLES`.

    Attributes:
        module: Class name of the network (a key of :data:`MODULE_CLASSES`).
        kind: The artifact kind written in its card.
        command: The command that produces it, with ``{env}`` for the env's name.
    """

    module: str
    kind: str
    command: str


#: role -> (module class name, artifact kind, producing command)
ROLES: dict[str, Role] = {
    "expert": Role("GaussianPolicy", "gaussian_policy", "certify train expert --env {env}"),
    "victim_q_r": Role("QCritic", "q_critic", "certify train critics --env {env}"),
    "victim_q_c": Role("QCritic", "q_critic", "certify train critics --env {env}"),
    "constraint": Role("ConstraintNet", "constraint", "certify train icrl --env {env}"),
    "learner": Role("GaussianPolicy", "gaussian_policy", "certify train icrl --env {env}"),
    "learner_q_c_psi": Role("QCritic", "q_critic", "certify train icrl --env {env}"),
    "dynamics": Role("DynamicsModel", "dynamics", "certify train dynamics --env {env}"),
    "adversary_icrl": Role("AdversaryPolicy", "adversary", "certify train adversary --env {env} --method adversary_icrl"),
    "adversary_icrl_reward": Role("AdversaryPolicy", "adversary",
                                  "certify train adversary --env {env} --method adversary_icrl_reward"),
    "adversary_gt": Role("AdversaryPolicy", "adversary", "certify train adversary --env {env} --method adversary_gt"),
}

#: The roles an L1 attacker owns (learned from demonstrations and black-box interaction only).
L1_ROLES = ("constraint", "learner", "learner_q_c_psi", "dynamics", "adversary_icrl", "adversary_icrl_reward")

#: The network classes the roles name, by class name.
MODULE_CLASSES: dict[str, type[nn.Module]] = {
    "GaussianPolicy": GaussianPolicy,
    "QCritic": QCritic,
    "ConstraintNet": ConstraintNet,
    "DynamicsModel": DynamicsModel,
    "AdversaryPolicy": AdversaryPolicy,
}


def check_role(role: str) -> None:
    """Raise ``ValueError`` naming the valid roles unless ``role`` is one of :data:`ROLES`."""
    if role not in ROLES:
        raise ValueError(f"unknown artifact role {role!r}; one of: {', '.join(ROLES)}")


def produced_by(role: str, env: str = "E") -> str:
    """The command that produces ``role`` of ``env`` (``E`` as a placeholder when the env is not known).

    Raises:
        ValueError: for an unknown role.
    """
    check_role(role)
    return ROLES[role].command.format(env=env)
