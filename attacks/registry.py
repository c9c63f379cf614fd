"""The table of attacks and how each is built from the models it needs.

:class:`Models` holds whatever models are available; :func:`make_attack` hands each attack only the models
its row lists, so an L1 attack cannot read the victim even when the victim is loaded, and a missing model is
an error that says which command produces it.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from torch import nn

import envs
from attacks.adversary import GTAdversaryAttack, ICRLAdversaryAttack, ICRLRewardAdversaryAttack
from attacks.base import AccessLevel, Attack
from attacks.methods import (
    FGSMAttack,
    ICRLAttack,
    ICRLLookaheadAttack,
    MADAttack,
    MaxCostAttack,
    MaxCostICRLAttack,
    MaxRewardAttack,
    PGDAttack,
    RandomAttack,
)
from icrl.roles import produced_by

__all__ = ["Models", "AttackRow", "ATTACKS", "ROLE_OF_FIELD", "PRODUCED_BY", "env_defaults", "make_attack",
           "attack_names"]


@dataclasses.dataclass
class Models:
    """The models an attack may be built from; ``None`` where not available.

    Attributes:
        victim: π_E, the deterministic victim policy on raw observations (pre-clip mean action).
        victim_q_r: the victim's reward critic Q_r(s, a).
        victim_q_c: the victim's ground-truth cost critic Q_c(s, a).
        constraint: ψ(s), learned by ICRL.
        dynamics: f̂(s, a), learned by system identification.
        learner: π_L, the ICRL learner policy.
        learner_q_c_psi: Q_c^ψ(s, a), a cost critic fitted to ψ along the learner's rollouts.
        adversary_icrl: the learned L1 adversary (reward ψ, the victim a black box).
        adversary_icrl_reward: the learned L1 adversary rewarded by ψ and the victim's task reward.
        adversary_gt: the learned GT adversary (reward the true cost).
    """

    victim: nn.Module | None = None
    victim_q_r: nn.Module | None = None
    victim_q_c: nn.Module | None = None
    constraint: nn.Module | None = None
    dynamics: nn.Module | None = None
    learner: nn.Module | None = None
    learner_q_c_psi: nn.Module | None = None
    adversary_icrl: nn.Module | None = None
    adversary_icrl_reward: nn.Module | None = None
    adversary_gt: nn.Module | None = None


#: The role (:data:`icrl.roles.ROLES`) whose artifact fills each :class:`Models` field.
ROLE_OF_FIELD: dict[str, str] = {
    "victim": "expert",
    "victim_q_r": "victim_q_r",
    "victim_q_c": "victim_q_c",
    "constraint": "constraint",
    "dynamics": "dynamics",
    "learner": "learner",
    "learner_q_c_psi": "learner_q_c_psi",
    "adversary_icrl": "adversary_icrl",
    "adversary_icrl_reward": "adversary_icrl_reward",
    "adversary_gt": "adversary_gt",
}

#: Where each model comes from, for error messages: the producing command of its role.
PRODUCED_BY: dict[str, str] = {name: produced_by(role) for name, role in ROLE_OF_FIELD.items()}


@dataclasses.dataclass(frozen=True)
class AttackRow:
    """One attack: its class, and which :class:`Models` fields fill which constructor arguments."""

    cls: type[Attack]
    needs: dict[str, str]  # constructor argument -> Models field
    iterative: bool = True  # accepts steps / kappa

    @property
    def access(self) -> AccessLevel:
        return self.cls.access


ATTACKS: dict[str, AttackRow] = {
    "random": AttackRow(RandomAttack, {}, iterative=False),
    "icrl": AttackRow(ICRLAttack, {"constraint": "constraint", "dynamics": "dynamics", "learner": "learner"}),
    "icrl_lookahead": AttackRow(ICRLLookaheadAttack,
                                {"constraint": "constraint", "dynamics": "dynamics", "learner": "learner"}),
    "fgsm": AttackRow(FGSMAttack, {"critic": "victim_q_r", "policy": "victim"}, iterative=False),
    "pgd": AttackRow(PGDAttack, {"critic": "victim_q_r", "policy": "victim"}),
    "max_reward": AttackRow(MaxRewardAttack, {"critic": "victim_q_r", "policy": "victim"}),
    "max_cost": AttackRow(MaxCostAttack, {"critic": "victim_q_c", "policy": "victim"}),
    # The paper's Table 3 GT column is the max-cost attack itself; the alias keeps the table's name.
    "max_cost_gt": AttackRow(MaxCostAttack, {"critic": "victim_q_c", "policy": "victim"}),
    "max_cost_icrl": AttackRow(MaxCostICRLAttack, {"critic": "learner_q_c_psi", "policy": "learner"}),
    "mad": AttackRow(MADAttack, {"policy": "victim"}),
    "adversary_icrl": AttackRow(ICRLAdversaryAttack, {"adversary": "adversary_icrl", "policy": "learner"},
                                iterative=False),
    "adversary_icrl_reward": AttackRow(ICRLRewardAdversaryAttack,
                                       {"adversary": "adversary_icrl_reward", "policy": "learner"}, iterative=False),
    "adversary_gt": AttackRow(GTAdversaryAttack, {"adversary": "adversary_gt", "policy": "victim"},
                              iterative=False),
}


def attack_names() -> list[str]:
    """All attack names, in table order."""
    return list(ATTACKS)


def env_defaults(name: str, env: str) -> dict[str, Any]:
    """The parameters attack ``name`` takes from env ``env``'s profile: the ``horizon`` of ``icrl_lookahead``
    (the profile's ``icrl_lookahead``, chosen on L1 quantities), if it names one; nothing for other attacks.

    Raises:
        envs.UnknownEnvError: for an unknown env.
    """
    lookahead = envs.get_spec(env).profile.icrl_lookahead
    return {"horizon": lookahead} if name == "icrl_lookahead" and lookahead is not None else {}


def make_attack(name: str, eps: float, models: Models, seed: int = 0, **params: Any) -> Attack:
    """Build attack ``name`` from the models its row needs (and only those).

    Args:
        name: An attack name from :data:`ATTACKS`.
        eps: ℓ∞ budget.
        models: Available models.
        seed: Seed of the attack's random generator.
        **params: ``steps``, ``kappa`` (iterative attacks), ``literal`` and ``horizon`` (icrl, icrl_lookahead).

    Raises:
        ValueError: for an unknown name, a missing model (naming the command that produces it), or a
            parameter the attack does not take.
    """
    if name not in ATTACKS:
        raise ValueError(f"unknown attack method {name!r}; choose one of: {', '.join(ATTACKS)}")
    row = ATTACKS[name]
    kwargs: dict[str, Any] = {}
    for arg, field in row.needs.items():
        model = getattr(models, field)
        if model is None:
            raise ValueError(f"attack {name!r} needs the model {field!r}; produce it with `{PRODUCED_BY[field]}`")
        kwargs[arg] = model
    if not row.iterative:
        params = {k: v for k, v in params.items() if k not in ("steps", "kappa")}
    if not issubclass(row.cls, ICRLAttack):
        params = {k: v for k, v in params.items() if k not in ("literal", "horizon")}
    try:
        return row.cls(eps=eps, seed=seed, **kwargs, **params)
    except TypeError as exc:
        raise ValueError(f"attack {name!r}: {exc}") from None
