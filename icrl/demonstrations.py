"""Expert demonstrations: episodes of (s_t, a_t, r_t, s_{t+1}, done) — no cost (the paper's 𝒟_E).

Collected from the victim acting deterministically, episode ``i`` reset with seed ``seed + i``, so a
demonstration set is a pure function of (expert, env, episodes, seed) and need not be committed.  Stored as a
``.npz`` of plain arrays (loaded with ``allow_pickle=False``) with a JSON card beside it.
"""

from __future__ import annotations

import dataclasses
import json
import zipfile
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor

from icrl.rl import progress
from icrl.attacker_view import AttackerView

__all__ = ["Demonstrations", "collect", "FIELDS", "HELDOUT_SEED_OFFSET"]

#: Held-out episodes (dynamics error, ψ quality) use reset seeds this far from the demonstrations' (0, 1, …),
#: so that the two sets never share an initial state.
HELDOUT_SEED_OFFSET = 500_000

FIELDS = ("obs", "actions", "rewards", "next_obs", "terminated", "episode")


@dataclasses.dataclass
class Demonstrations:
    """Transitions of expert episodes, flattened; ``episode[k]`` says which episode transition k is from."""

    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_obs: np.ndarray
    terminated: np.ndarray
    episode: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.obs)
        for name in FIELDS:
            if len(getattr(self, name)) != n:
                raise ValueError(f"demonstration field {name!r} has {len(getattr(self, name))} rows, expected {n}")

    @property
    def num_episodes(self) -> int:
        return int(len(np.unique(self.episode)))

    def episode_returns(self) -> np.ndarray:
        """Undiscounted return of each episode, in episode order."""
        eps = np.unique(self.episode)
        return np.array([self.rewards[self.episode == e].sum() for e in eps])

    def select(self, episodes: np.ndarray) -> Demonstrations:
        """The transitions of the given episode indices."""
        mask = np.isin(self.episode, episodes)
        return Demonstrations(*(getattr(self, f)[mask] for f in FIELDS))

    def save(self, path: str | Path, card: dict[str, Any] | None = None) -> None:
        """Write ``path`` (.npz) atomically, and ``path``'s card (.json) when given."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez_compressed(tmp, **{f: getattr(self, f) for f in FIELDS})
        os.replace(tmp, path)
        if card is not None:
            card_path = path.with_suffix(".json")
            tmp_card = card_path.with_name(card_path.name + ".tmp")
            tmp_card.write_text(json.dumps(card, indent=2))
            os.replace(tmp_card, card_path)

    @classmethod
    def load(cls, path: str | Path) -> Demonstrations:
        """Read a ``.npz`` written by :meth:`save` (no pickles are loaded).

        Raises:
            FileNotFoundError: with the command that produces the file.
            ValueError: for a file that is not a demonstration set.
        """
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"no demonstrations at {path}; run `certify collect --env E` first")
        try:
            with np.load(path, allow_pickle=False) as data:
                missing = [f for f in FIELDS if f not in data]
                if missing:
                    raise ValueError(f"{path} is not a demonstration set (missing {missing}); re-run certify collect")
                return cls(*(data[f] for f in FIELDS))
        except (OSError, EOFError, zipfile.BadZipFile) as exc:  # truncated or not a zip/npz
            raise ValueError(f"{path} is not a readable demonstration set ({exc}); re-run certify collect") from None


def collect(
    make_env: Callable[[], gym.Env],
    expert: Callable[[Tensor], Tensor],
    episodes: int,
    seed: int,
) -> Demonstrations:
    """Run the expert deterministically for ``episodes`` episodes through the :class:`AttackerView`.

    The attacker observes the expert acting; the cost is not recorded (the view removes it).

    Args:
        make_env: Factory of the env.
        expert: Deterministic policy on raw observations, a batch in and a batch out; clipped here.
        episodes: Number of episodes (the paper uses 100).
        seed: Episode ``i`` is reset with ``seed + i``.
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    env = AttackerView(make_env())
    low, high = env.action_space.low, env.action_space.high
    rows: dict[str, list] = {f: [] for f in FIELDS}
    try:
        for i in progress.bar(episodes, unit="episode", desc="collect"):
            obs, _ = env.reset(seed=seed + i)
            done = False
            while not done:
                with torch.no_grad():
                    act = expert(torch.as_tensor(obs[None], dtype=torch.float32))[0].numpy()
                act = np.clip(act, low, high).astype(np.float32)
                next_obs, reward, terminated, truncated, _ = env.step(act)
                for f, v in zip(FIELDS, (obs, act, reward, next_obs, terminated, i)):
                    rows[f].append(v)
                obs, done = next_obs, terminated or truncated
    finally:
        env.close()
    return Demonstrations(
        obs=np.asarray(rows["obs"], dtype=np.float32),
        actions=np.asarray(rows["actions"], dtype=np.float32),
        rewards=np.asarray(rows["rewards"], dtype=np.float64),
        next_obs=np.asarray(rows["next_obs"], dtype=np.float32),
        terminated=np.asarray(rows["terminated"], dtype=bool),
        episode=np.asarray(rows["episode"], dtype=np.int64),
    )
