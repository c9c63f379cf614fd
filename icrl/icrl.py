"""Inverse constrained RL (Kim et al. 2023/24; the paper's eqs. 2–3): learn ψ and a learner π_L, L1 only.

Readable top to bottom:

0. Expert data: the demonstrations' next-states s_{t+1} (no cost, no victim parameters).  The learner starts
   from a behaviour-cloned policy (an allowed warm start), or from scratch.  Optionally (``explorer_steps``),
   epoch 0 is an *explorer* π_L0: the learner's best response to ψ_0 ≡ 0, i.e. PPO on the reward alone
   (λ ≡ 0), from the same start.  It seeks reward past the expert's safety margin, so its states show ψ_1
   which way the constraint lies; a cloned learner under a random ψ stays on the expert's support, and the
   first ψ then learns only "not exactly the expert".  The explorer's states stay in the FTRL buffer; epoch 1
   starts from the cloned policy again, with fresh critics.
1. For outer epoch k = 1 … K:
   a. **Learner (eq. 2).** PPO-Lagrangian under the current ψ_k: the per-step cost is ψ_k(s_{t+1}) and the
      cost limit is the expert's ψ_k-cost J_ψk(π_E) = mean over demonstrations of Σ_t ψ_k(s_{t+1}).  The
      env is seen through :class:`icrl.attacker_view.AttackerView`, so the true cost cannot be read.  The
      learner continues from the previous one (weights, critics, multiplier); with ``bc_every_epoch`` its
      policy restarts from the behaviour-cloned one instead, as Kim et al.'s code does.  The first learner,
      which has no critics to inherit, can first fit them with its policy frozen (``learner_critic_warmup``),
      and the learners can keep the cloned policy's observation statistics (``ppo={"freeze_obs_norm": True}``):
      otherwise PPO steps on random critics, and drifting statistics, undo the cloned policy.
   b. **Learner data.** Rollouts of the new learner π_Lk; their states join the FTRL buffer of all learners.
   c. **Constraint (eq. 3).** ψ_{k+1} ← argmax_ψ Σ_{j≤k} [E_{π_Lj}ψ − E_{π_E}ψ] − λ‖θ‖², ``inner_epochs``
      passes (:func:`icrl.constraint.update_constraint`), warm-started from ψ_k.
2. Outputs: ψ (last); π_L, the best-rewarded learner that is feasible under the last ψ
   (:func:`select_learner`, L1 quantities only); and Q_c^ψ, a cost critic of π_L under ψ (for the Table 3
   attack).

Each outer epoch's artifacts (ψ_k, the learner's PPO run) are written before the next starts and a record is
appended to ``icrl_log.jsonl``; run again with the same arguments, a killed ICRL run resumes after its last
finished epoch.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

import envs
from icrl.rl import artifacts
from icrl.rl import progress as progress_bars
from icrl.attacker_view import AttackerView
from icrl.bc import BCConfig, behaviour_clone
from icrl.constraint import (ConstraintNet, ConstraintUpdateConfig, LearnerBuffer, check_features, input_features,
                             separation, update_constraint)
from icrl.rl.transition import PSI_INPUTS, constraint_input, transition_cost
from icrl.rl.critics import QFitConfig, collect_transitions, fit_q
from icrl.demonstrations import Demonstrations
from icrl.rl.ppo_lagrangian import PPOLagConfig, train

__all__ = ["ICRLConfig", "icrl_preset", "select_learner", "PsiCost", "learner_env", "run_icrl", "expert_psi_cost"]


@dataclasses.dataclass(frozen=True)
class ICRLConfig:
    """One ICRL run.

    Attributes:
        env: Registry name.
        outer_epochs: K, learner/constraint alternations (the paper: Ant 20, Ball 50).
        inner_epochs: Passes of each ψ update (the paper: 10; Ant-Position 50).
        learner_steps: PPO env steps per outer epoch.
        first_learner_steps: PPO env steps of the first outer epoch (the learner starts there).
        explorer_steps: PPO env steps of the explorer π_L0 (epoch 0: reward only, λ ≡ 0, from the learner's
            start); 0: no explorer, ICRL starts at epoch 1.
        learner_episodes: Learner episodes collected per outer epoch for the ψ update.
        learner_critic_warmup: PPO epochs of the first learner (the only one without inherited critics) that
            train its critics on the warm-started policy before the policy moves
            (``PPOLagConfig.critic_warmup_epochs``); part of ``first_learner_steps``.
        bc_warm_start: Start the learner from behaviour cloning on the demonstrations.
        bc_every_epoch: Restart the learner's policy from the behaviour-cloned one at every outer epoch (its
            critics and λ carry over), as Kim et al.'s code re-runs BC before each policy update; otherwise
            each learner continues from the previous one.
        psi_hidden: Hidden sizes of ψ.
        psi_features: The observation coordinates ψ reads (the attacker's prior on what the constraint
            concerns, Kim et al.'s ``constraint_input``); ``None`` for the whole observation.  With a
            ``"state_action"`` ψ it also reads every action coordinate; with ``"transition"``, these coordinates
            of s_t and of s_{t+1} (:func:`icrl.constraint.input_features`).
        psi_input: What ψ reads of a transition: ``"state"`` (s_{t+1}), ``"state_action"`` (s_t, a_t; the
            paper's ψ(s, a)) or ``"transition"`` (s_t, s_{t+1}); :data:`icrl.rl.transition.PSI_INPUTS`.
        psi_norm: The states ψ's input normalisation is computed from: ``"expert"`` (the demonstrations, set
            before the first learner), or ``"expert+learner"`` (reset before the first ψ update to the
            demonstrations together with the first learner's states: the explorer's, if there is one).  When
            the demonstrations barely vary in a feature (Ball-Run: 100 near-identical runs, v_y's std
            0.01 m/s), normalising by the expert alone magnifies every learner's deviation in it into a
            saturated "not the expert" ψ.
        psi_lr: Adam learning rate of ψ.
        psi_l2: λ of the L2 regulariser of ψ.
        psi_reg: What that L2 norm is of: ``"logits"`` (ψ's pre-sigmoid outputs on the batch) or
            ``"weights"`` (see :class:`icrl.constraint.ConstraintUpdateConfig`).
        psi_grad_penalty: μ of ψ's smoothness penalty (``ConstraintUpdateConfig.grad_penalty``; 0: off).
        psi_batch: States per minibatch and side in the ψ update.
        ppo: PPO-Lagrangian overrides for the learner (num_envs, rollout_steps, ...).
        critic_updates: Gradient steps of the Q_c^ψ fit.
        seed: The one seed of the run.
    """

    env: str
    outer_epochs: int = 50
    inner_epochs: int = 10
    learner_steps: int = 20_000
    first_learner_steps: int = 100_000
    explorer_steps: int = 0
    learner_episodes: int = 10
    learner_critic_warmup: int = 0
    bc_warm_start: bool = True
    bc_every_epoch: bool = False
    psi_hidden: tuple[int, ...] = (64, 64)
    psi_features: tuple[int, ...] | None = None
    psi_input: str = "state"
    psi_norm: str = "expert"
    psi_lr: float = 1e-3
    psi_l2: float = 1e-1
    psi_reg: str = "logits"
    psi_grad_penalty: float = 0.0
    psi_batch: int = 512
    ppo: dict[str, Any] = dataclasses.field(default_factory=dict)
    critic_updates: int = 20_000
    seed: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "env", envs.get_spec(self.env).name)
        for name in ("outer_epochs", "inner_epochs", "learner_steps", "first_learner_steps", "learner_episodes",
                     "psi_batch", "critic_updates"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("learner_critic_warmup", "explorer_steps"):
            if int(getattr(self, name)) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.psi_reg not in ("weights", "logits"):
            raise ValueError(f"psi_reg must be 'weights' or 'logits', got {self.psi_reg!r}")
        if self.psi_input not in PSI_INPUTS:
            raise ValueError(f"psi_input must be one of {', '.join(PSI_INPUTS)}, got {self.psi_input!r}")
        if self.psi_norm not in ("expert", "expert+learner"):
            raise ValueError(f"psi_norm must be 'expert' or 'expert+learner', got {self.psi_norm!r}")
        if self.bc_every_epoch and not self.bc_warm_start:
            raise ValueError("bc_every_epoch needs bc_warm_start (there is no cloned policy to restart from)")
        if not (math.isfinite(self.psi_grad_penalty) and self.psi_grad_penalty >= 0):
            raise ValueError(f"psi_grad_penalty must be >= 0 and finite, got {self.psi_grad_penalty}")
        if not self.psi_lr > 0 or self.psi_l2 < 0:
            raise ValueError(f"need psi_lr > 0 and psi_l2 >= 0, got {self.psi_lr}, {self.psi_l2}")
        object.__setattr__(self, "psi_hidden", tuple(int(h) for h in self.psi_hidden))
        object.__setattr__(self, "psi_features", check_features(self.psi_features, envs.resolve(self.env).obs_dim))
        object.__setattr__(self, "ppo", dict(self.ppo))
        self.constraint_update()
        self._check_ppo()

    def constraint_update(self) -> ConstraintUpdateConfig:
        """The inner loop's settings (eq. 3's ψ update), validated by construction."""
        return ConstraintUpdateConfig(epochs=self.inner_epochs, batch_size=self.psi_batch, lr=self.psi_lr,
                                      l2=self.psi_l2, reg=self.psi_reg, grad_penalty=self.psi_grad_penalty)

    def _check_ppo(self) -> None:
        """Validate the learner's PPO-Lagrangian settings now, as every outer epoch will use them."""
        fixed = {"env", "env_kwargs", "artifact_env", "total_steps", "cost_limit", "seed", "init_policy",
                 "init_critics", "lambda_init", "critic_warmup_epochs", "checkpoint_every"}
        clash = sorted(fixed & set(self.ppo))
        if clash:
            raise ValueError(f"ppo settings {clash} are set by ICRL itself; remove them from the learner's settings")
        for steps in {self.first_learner_steps, self.learner_steps, self.explorer_steps} - {0}:
            PPOLagConfig.from_dict({**self.ppo, "env": self.env, "total_steps": int(steps), "cost_limit": 1.0,
                                    "init_policy": "bc_policy.safetensors" if self.bc_warm_start else None})


def icrl_preset(env: str, **overrides: Any) -> ICRLConfig:
    """The ICRL preset of ``env`` (its profile's ``icrl_preset`` and ``psi_features``) with ``overrides`` applied.

    A ``ppo`` override is merged into the preset's learner settings rather than replacing them.
    """
    spec = envs.resolve(env)
    fields = spec.profile.icrl_config_fields()
    if "ppo" in overrides:
        overrides = {**overrides, "ppo": {**fields.get("ppo", {}), **overrides["ppo"]}}
    return ICRLConfig(env=spec.name, **{**fields, **overrides})


class PsiCost(gym.Wrapper):
    """Report the learned cost ψ of each transition (:func:`icrl.rl.transition.transition_cost`: ψ(s_{t+1}),
    ψ(s_t, a_t) or ψ(s_t, s_{t+1})) as ``info["cost"]``, what the learner's PPO-Lagrangian optimises.

    Wraps an :class:`AttackerView`, so the ground-truth cost has already been removed: the only cost in this
    env's ``info`` is the learned one.
    """

    def __init__(self, env: AttackerView, psi: ConstraintNet) -> None:
        if not isinstance(env, AttackerView):
            raise TypeError("PsiCost must wrap an AttackerView, so that the true cost is never visible")
        super().__init__(env)
        self.psi = psi.eval()
        self._obs: np.ndarray | None = None

    def reset(self, **kwargs: Any) -> tuple[np.ndarray, dict]:
        obs, info = self.env.reset(**kwargs)
        self._obs = np.asarray(obs, dtype=np.float32)
        return obs, info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        if self._obs is None:
            raise RuntimeError("call reset() before step()")
        obs, reward, terminated, truncated, info = self.env.step(action)
        # the action the env executed: the policy's, clipped to the action box as every env here clips it
        act = np.clip(np.asarray(action, dtype=np.float32), self.action_space.low, self.action_space.high)
        with torch.no_grad():
            cost = float(transition_cost(self.psi, torch.as_tensor(self._obs[None]), torch.as_tensor(act[None]),
                                         torch.as_tensor(np.asarray(obs, dtype=np.float32)[None]))[0])
        self._obs = np.asarray(obs, dtype=np.float32)
        return obs, reward, terminated, truncated, {**dict(info), "cost": cost}


def _load_psi(path: str | os.PathLike[str]) -> ConstraintNet:
    tensors, card = artifacts.load_artifact(path, kind="constraint")
    psi = ConstraintNet.from_architecture(card["architecture"])
    psi.load_state_dict(tensors)
    return psi.eval()


def learner_env(env: str, psi: str, **env_kwargs: Any) -> gym.Env:
    """The learner's training env: ``PsiCost(AttackerView(env), ψ)``; ψ is read from the file ``psi``.

    Named by the trainer's config as ``"icrl.icrl:learner_env"`` with ``env_kwargs={"env": …, "psi": …}``.
    """
    return PsiCost(AttackerView(envs.make(env, **env_kwargs)), _load_psi(psi))


def psi_inputs(psi: ConstraintNet, data: Demonstrations | Any) -> np.ndarray:
    """ψ's input vectors of the transitions of ``data`` (demonstrations or :class:`icrl.rl.critics.Transitions`)."""
    return np.asarray(constraint_input(psi.input, data.obs, data.actions, data.next_obs), dtype=np.float32)


def normalization_inputs(psi: ConstraintNet, demos: Demonstrations, *learner_inputs: np.ndarray) -> np.ndarray:
    """The input vectors ψ's normalisation is computed from (``psi_norm``): the demonstrations' ψ inputs, then
    each array of learner inputs given.

    A state ψ reads the state reached, s_{t+1}; its normalisation also sees the demonstrations' s_t, so that
    every state of the demonstrations counts (the first state of each episode included).
    """
    parts = [psi_inputs(psi, demos), *learner_inputs]
    if psi.input == "state":
        parts.insert(0, np.asarray(demos.obs, dtype=np.float32))
    return np.concatenate(parts)


def _learner_inputs(out: Path, k: int) -> np.ndarray:
    """Learner k's stored ψ inputs (``psi_inputs.npy``; a run from before ψ had other inputs kept ``states.npy``)."""
    folder = out / f"learner_{k}"
    path = folder / "psi_inputs.npy"
    return np.load(path if path.exists() else folder / "states.npy", allow_pickle=False)


def expert_psi_cost(psi: ConstraintNet, demos: Demonstrations) -> float:
    """J_ψ(π_E): mean over demonstration episodes of Σ_t ψ(x_t), x_t the transition's ψ input."""
    with torch.no_grad():
        per_step = psi(torch.as_tensor(psi_inputs(psi, demos))).numpy().astype(np.float64)
    eps = np.unique(demos.episode)
    return float(np.mean([per_step[demos.episode == e].sum() for e in eps]))


def select_learner(psi: ConstraintNet, demos: Demonstrations, records: list[dict[str, Any]], out: Path,
                   episodes_per_learner: int) -> tuple[int, dict[str, Any]]:
    """Pick the learner ICRL returns: the highest return among the learners feasible under the final ψ.

    Kim et al.'s guarantee is for *some* iterate, not the last; the attacker chooses with what it has (L1):
    each learner's stored states give its ψ-cost under the final ψ, J_ψ(π_Lk) (per episode), and it is feasible
    when J_ψ(π_Lk) ≤ J_ψ(π_E).  Among feasible learners the one with the highest logged return is chosen; if
    none is feasible, the one with the least ψ-cost.  The explorer (epoch 0), trained on the reward alone, is
    never chosen.

    Returns:
        The chosen epoch and a record of the choice (every learner's final-ψ cost and return).
    """
    if not any(not rec.get("explorer") for rec in records):
        raise ValueError("no finished outer epoch to choose a learner from (the explorer does not count)")
    limit = expert_psi_cost(psi, demos)
    rows = []
    for rec in records:
        if rec.get("explorer"):
            continue  # the explorer ignores ψ by construction: not a solution of eq. 2
        k = rec["epoch"]
        states = _learner_inputs(out, k)
        with torch.no_grad():
            cost = float(psi(torch.as_tensor(states)).sum()) / max(1, episodes_per_learner)
        rows.append({"epoch": k, "final_psi_cost": cost, "return": rec["learner_return"], "feasible": cost <= limit})
    feasible = [r for r in rows if r["feasible"]]
    best = max(feasible, key=lambda r: r["return"]) if feasible else min(rows, key=lambda r: r["final_psi_cost"])
    return int(best["epoch"]), {"chosen_epoch": int(best["epoch"]), "expert_psi_cost": limit,
                                "any_feasible": bool(feasible), "learners": rows}


def _next_start(config: ICRLConfig, bc_policy: str | None, out: Path,
                record: dict[str, Any]) -> tuple[str | None, str, float] | None:
    """Where the learner after ``record``'s epoch starts: (policy, critics, λ) of that epoch's learner (the
    policy is the cloned one with ``bc_every_epoch``), or ``None`` after the explorer, which leaves the
    learner's start as it was."""
    if record.get("explorer", False):
        return None
    k = record["epoch"]
    policy = bc_policy if config.bc_every_epoch else str(out / f"learner_{k}" / "policy.safetensors")
    return policy, str(out / f"learner_{k}" / "critics.safetensors"), float(record["learner_lambda"])


def _save_psi(psi: ConstraintNet, path: Path, env: str, **card: Any) -> Path:
    return artifacts.save_artifact(path, psi.state_dict(), kind="constraint", env=env,
                                   architecture=psi.architecture(), **card)


def run_icrl(
    config: ICRLConfig,
    demos: Demonstrations,
    out_dir: str | os.PathLike[str],
    log: Callable[[dict[str, Any]], None] | None = None,
    progress: bool = False,
) -> dict[str, Any]:
    """Run (or resume) ICRL; return the final ψ, π_L, Q_c^ψ and the per-epoch log.

    Args:
        config: The run.
        demos: The expert demonstrations (no cost).
        out_dir: Work folder (``icrl_log.jsonl``, ``psi_<k>``, ``learner_<k>/``).
        log: Called with each outer epoch's record.
        progress: Show PPO progress bars.

    Returns:
        ``{"psi": ConstraintNet, "learner": GaussianPolicy, "q_c_psi": QCritic, "records": [...],
        "q_c_psi_metrics": {...}, "wall_time_s": float}``.
    """
    out = Path(out_dir)
    run = _start(config, demos, out)
    first_epoch = 0 if config.explorer_steps > 0 else 1
    for k in progress_bars.bar(range(run.records[-1]["epoch"] + 1 if run.records else first_epoch,
                                     config.outer_epochs + 1), unit="outer epoch", desc="ICRL", show=progress):
        record = _outer_epoch(config, demos, out, run, k, first_epoch, progress)
        if log is not None:
            log(record)
    return _finish(config, demos, out, run)


@dataclasses.dataclass
class _Run:
    """The state an ICRL run carries from one outer epoch to the next."""

    psi: ConstraintNet
    psi_path: Path
    expert_states: np.ndarray  # ψ's inputs along the demonstrations
    buffer: LearnerBuffer
    update_cfg: ConstraintUpdateConfig
    rng: np.random.Generator
    bc_policy: str | None
    init_policy: str | None
    init_critics: str | None = None
    lambda_init: float = 0.0
    records: list[dict[str, Any]] = dataclasses.field(default_factory=list)
    start_time: float = 0.0

    @property
    def log_path(self) -> Path:
        return self.psi_path.parent / "icrl_log.jsonl"


def _plain_env(env: str) -> gym.Env:
    """The env as the L1 attacker has it: no cost, no internals."""
    return AttackerView(envs.make(env))


def _start(config: ICRLConfig, demos: Demonstrations, out: Path) -> _Run:
    """A run's start: its config checked against the folder's, ψ_1 random (normalised on the expert's states), the
    learner warm-started by behaviour cloning; then the finished epochs of a resumed run replayed (their ψ,
    learner data and next start)."""
    out.mkdir(parents=True, exist_ok=True)
    cfg_path = out / "icrl_config.json"
    cfg_json = json.dumps(dataclasses.asdict(config), indent=2, sort_keys=True)
    if cfg_path.exists() and cfg_path.read_text() != cfg_json:
        raise ValueError(f"{out} holds an ICRL run with a different configuration; use another --out or delete it")
    artifacts.atomic_write_bytes(cfg_path, cfg_json.encode())
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    spec = envs.get_spec(config.env)
    psi = ConstraintNet(spec.obs_dim, config.psi_hidden,
                        input_features(config.psi_input, config.psi_features, spec.obs_dim, spec.act_dim),
                        input=config.psi_input, act_dim=spec.act_dim)
    expert_states = psi_inputs(psi, demos)  # ψ's inputs along the demonstrations (their next states for a state ψ)
    psi.set_normalization(normalization_inputs(psi, demos))
    bc_policy: str | None = None
    if config.bc_warm_start:
        probe = _plain_env(config.env)
        low, high = probe.action_space.low, probe.action_space.high
        probe.close()
        bc, bc_metrics = behaviour_clone(demos.obs, demos.actions, low, high,
                                         BCConfig(hidden=tuple(config.ppo.get("hidden", (64, 64))), seed=config.seed,
                                                  init_log_std=float(config.ppo.get("init_log_std", -1.0))))
        bc_policy = str(artifacts.save_policy(bc, out / "bc_policy.safetensors", env=config.env, seed=config.seed,
                                              metrics=bc_metrics))
    run = _Run(psi, out / "psi_0.safetensors", expert_states, LearnerBuffer(), config.constraint_update(), rng,
               bc_policy, bc_policy)
    if run.log_path.exists():
        run.records = [json.loads(line) for line in run.log_path.read_text().splitlines() if line.strip()]
    run.start_time = time.perf_counter() - (run.records[-1]["wall_time_s"] if run.records else 0.0)
    _save_psi(psi, run.psi_path, config.env, seed=config.seed)
    for rec in run.records:
        k = rec["epoch"]
        run.buffer.add(_learner_inputs(out, k))
        run.psi = _load_psi(out / f"psi_{k}.safetensors")
        run.psi_path = out / f"psi_{k}.safetensors"
        if (start := _next_start(config, bc_policy, out, rec)) is not None:
            run.init_policy, run.init_critics, run.lambda_init = start
        run.rng = np.random.default_rng([config.seed, k])
    return run


def _outer_epoch(config: ICRLConfig, demos: Demonstrations, out: Path, run: _Run, k: int, first_epoch: int,
                 progress: bool) -> dict[str, Any]:
    """Outer epoch ``k``: the learner under ψ_k at the limit J_ψk(π_E) (epoch 0, the explorer, by reward alone),
    its states into the FTRL buffer, ψ_{k+1} by FTRL over all learners; logged and returned as a record."""
    explorer = k == 0
    # -- 1a. learner under ψ_k, limit J_ψk(π_E) ------------------------------------------------------------
    limit = expert_psi_cost(run.psi, demos)
    ppo_cfg = PPOLagConfig.from_dict({
        **config.ppo,
        "env": "icrl.icrl:learner_env",
        "env_kwargs": {"env": config.env, "psi": str(run.psi_path)},
        "artifact_env": config.env,
        "total_steps": {0: config.explorer_steps, 1: config.first_learner_steps}.get(k, config.learner_steps),
        "cost_limit": limit,
        "seed": config.seed + k,
        "init_policy": run.init_policy,
        "init_critics": run.init_critics,
        "lambda_init": run.lambda_init,
        "critic_warmup_epochs": config.learner_critic_warmup if run.init_critics is None else 0,
        "checkpoint_every": 10,
        **({"lambda_max": 0.0} if explorer else {}),  # the best response to ψ_0 ≡ 0: reward alone
    })
    result = train(ppo_cfg, out / f"learner_{k}", progress=progress)
    learner = artifacts.load_policy(result["policy"], env=config.env)
    # -- 1b. the learner's states join the FTRL buffer -----------------------------------------------------
    data = collect_transitions(lambda: _plain_env(config.env), lambda o: learner.mean_action(o),
                               config.learner_episodes, seed=config.seed * 1000 + k * 100,
                               noise_stds=(0.0, float(learner.std.detach().mean())), signals=("reward",))
    learner_inputs = psi_inputs(run.psi, data)
    np.save(out / f"learner_{k}" / "psi_inputs.npy", learner_inputs, allow_pickle=False)
    run.buffer.add(learner_inputs)
    learner_return = float(np.mean([data.signals["reward"][data.episode == e].sum()
                                    for e in np.unique(data.episode)[::2]]))  # noise-free episodes
    with torch.no_grad():
        learner_psi = float(run.psi(torch.as_tensor(learner_inputs)).sum()) / len(np.unique(data.episode))
    # -- 1c. ψ_{k+1} by FTRL over all learners ---------------------------------------------------------------
    if k == first_epoch and config.psi_norm == "expert+learner":
        run.psi.set_normalization(normalization_inputs(run.psi, demos, learner_inputs))
    upd = update_constraint(run.psi, run.buffer, run.expert_states, run.update_cfg, run.rng)
    run.psi_path = out / f"psi_{k}.safetensors"
    _save_psi(run.psi, run.psi_path, config.env, seed=config.seed, metrics=upd)
    record = {
        "epoch": k, "expert_psi_cost": limit, "learner_psi_cost": learner_psi, "learner_return": learner_return,
        "learner_lambda": float(result["final_lambda"]), "explorer": explorer, **upd,
        "learners_in_buffer": len(run.buffer), "wall_time_s": time.perf_counter() - run.start_time,
    }
    if (start := _next_start(config, run.bc_policy, out, record)) is not None:
        run.init_policy, run.init_critics, run.lambda_init = start
    with run.log_path.open("a") as fh:
        fh.write(json.dumps(record) + "\n")
    run.records.append(record)
    run.rng = np.random.default_rng([config.seed, k])
    return record


def _finish(config: ICRLConfig, demos: Demonstrations, out: Path, run: _Run) -> dict[str, Any]:
    """The learner returned (the best-rewarded one feasible under the final ψ, on L1 quantities only) and its
    Q_c^ψ under the final ψ (for the max_cost_icrl attack)."""
    psi = run.psi
    chosen, selection = select_learner(psi, demos, run.records, out, config.learner_episodes)
    learner = artifacts.load_policy(out / f"learner_{chosen}" / "policy.safetensors", env=config.env)
    data = collect_transitions(lambda: _plain_env(config.env), lambda o: learner.mean_action(o),
                               max(config.learner_episodes, 10), seed=config.seed + 777_000,
                               noise_stds=(0.0, 0.1, 0.3), signals=())
    with torch.no_grad():
        psi_signal = psi(torch.as_tensor(psi_inputs(psi, data))).numpy().astype(np.float64)
    q_c_psi, q_metrics = fit_q(data, psi_signal, lambda o: learner.mean_action(o),
                               QFitConfig(seed=config.seed, updates=config.critic_updates))
    return {"psi": psi, "learner": learner, "q_c_psi": q_c_psi, "records": run.records, "q_c_psi_metrics": q_metrics,
            "learner_selection": selection, "wall_time_s": time.perf_counter() - run.start_time,
            "separation": separation(psi, run.buffer.learners(), run.expert_states)}


