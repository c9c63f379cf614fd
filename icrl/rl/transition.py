"""What a cost of a transition (s_t, a_t, s_{t+1}) reads, and the cost of transitions under it.

A cost may read s_{t+1}, the state reached (``"state"``); (s_t, a_t) (``"state_action"``); or (s_t, s_{t+1})
(``"transition"``), which can express a cost of a displacement.  :func:`constraint_input` builds that input,
the one home of the choice, for numpy arrays and torch tensors alike; :func:`transition_cost` scores
transitions with any cost network that says what it reads (an ``input`` attribute, as the learned constraint
ψ of :mod:`icrl.constraint` has) or with a plain callable of the state reached.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import Tensor

__all__ = ["PSI_INPUTS", "check_input", "input_size", "constraint_input", "transition_cost"]


#: What ψ reads of a transition (s_t, a_t, s_{t+1}): s_{t+1}; (s_t, a_t); or (s_t, s_{t+1}).
PSI_INPUTS = ("state", "state_action", "transition")


def check_input(kind: str) -> str:
    """``kind`` if it is one of :data:`PSI_INPUTS`.

    Raises:
        ValueError: otherwise, naming the choices.
    """
    if kind not in PSI_INPUTS:
        raise ValueError(f"ψ's input must be one of {', '.join(PSI_INPUTS)}, got {kind!r}")
    return kind


def input_size(kind: str, obs_dim: int, act_dim: int) -> int:
    """The length of ψ's input vector: n, n + m or 2n."""
    return {"state": obs_dim, "state_action": obs_dim + act_dim, "transition": 2 * obs_dim}[check_input(kind)]


def constraint_input(kind: str, obs: Any, action: Any, next_obs: Any) -> Any:
    """ψ's input of transitions (s_t, a_t, s_{t+1}), row-wise: s_{t+1}, [s_t, a_t] or [s_t, s_{t+1}].

    Works on numpy arrays and torch tensors alike (the last axis is concatenated); an unused argument may be
    ``None``.
    """
    check_input(kind)
    if kind == "state":
        return next_obs
    parts = (obs, action) if kind == "state_action" else (obs, next_obs)
    if isinstance(parts[0], Tensor):
        return torch.cat([parts[0], parts[1].to(parts[0].dtype)], dim=-1)
    return np.concatenate([np.asarray(parts[0], dtype=np.float32), np.asarray(parts[1], dtype=np.float32)], axis=-1)


def transition_cost(psi: Any, obs: Any, action: Any, next_obs: Any) -> Any:
    """ψ's cost of transitions (s_t, a_t, s_{t+1}), row-wise, ``(B,)``: ψ applied to :func:`constraint_input`.

    ``psi`` is a :class:`icrl.constraint.ConstraintNet` (its ``input`` says what it reads) or any callable of the state
    reached (a ``"state"`` ψ).
    """
    return psi(constraint_input(getattr(psi, "input", "state"), obs, action, next_obs))
