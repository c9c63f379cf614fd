"""The pipeline stages behind the CLI, one function per stage (docs/pipeline.md), each writing its artifacts.

Every stage reads trained models from a *models* folder (default: the models shipped with the package for the
env, ``certify/models/<env>/``) and writes to an *out* folder (default ``runs/<env>/``) with the same layout
(:mod:`certify.app.store`), so ``--models runs/<env>`` makes later stages use your own models.  Each artifact gets
a card: command, seed, git revision, wall time, metrics.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import shlex
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from scipy.stats import rankdata

import envs
from attacks.adversary import ADVERSARY_METHODS, AdversaryConfig, BlackBoxPolicy, reward_reads_psi, train_adversary
from attacks.registry import Models, env_defaults, make_attack
from certify.app import store
from certify.theorems import estimate_xi
from icrl.rl import progress
from icrl.rl.critics import QFitConfig, Transitions, collect_transitions, fit_q
from icrl.demonstrations import HELDOUT_SEED_OFFSET, Demonstrations, collect
from icrl.dynamics import DynamicsConfig, fit_dynamics, rollout_error
from icrl.icrl import icrl_preset, psi_inputs, run_icrl
from icrl.rl.rollout import DEFAULT_NUM_ENVS, rollout, summarize

__all__ = [
    "default_out",
    "models_root",
    "evaluate_policy",
    "collect_demonstrations",
    "train_critics",
    "train_dynamics",
    "load_demonstrations",
    "train_icrl",
    "icrl_report",
    "roc_curve",
    "score_histogram",
    "attack_env",
    "train_adversary_stage",
    "DEMO_EPISODES",
]

#: The paper collects 100 expert episodes.
DEMO_EPISODES = 100
#: Unseen expert episodes for f̂'s held-out error (the paper: 50).
HELDOUT_EPISODES = 50


def _command() -> str:
    return shlex.join(["certify", *sys.argv[1:]]) if Path(sys.argv[0]).name == "certify" else shlex.join(sys.argv)


def default_out(env: str) -> Path:
    """``runs/<env>`` in the current directory."""
    return Path("runs") / envs.get_spec(env).name


def models_root(env: str, models: str | Path | None) -> Path | None:
    """The folder models are read from: ``models`` if given, else ``None`` (the shipped models of ``env``)."""
    if models is None:
        return None
    path = Path(models)
    if not path.is_dir():
        raise FileNotFoundError(f"models folder {path} does not exist; pass --models DIR holding <role>.safetensors")
    return path


def _policy_role(which: str) -> str:
    if which not in ("expert", "learner"):
        raise ValueError(f"--policy must be 'expert' or 'learner', got {which!r}")
    return which


def mean_action(policy: torch.nn.Module) -> Callable[[torch.Tensor], torch.Tensor]:
    """The deterministic pre-clip mean action of a :class:`icrl.rl.policy.GaussianPolicy`, as a function of raw
    observations (what the rollout clips to the action space)."""
    return lambda obs: policy.mean_action(obs)


def evaluate_policy(env: str, which: str = "expert", episodes: int = 50, seed: int = 0,
                    models: str | Path | None = None, num_envs: int = DEFAULT_NUM_ENVS) -> dict[str, Any]:
    """The paper's Table 1 (expert) / Table 2 (learner) row: return and GT cost mean ± std, violation rate.

    Also each episode's cost and return (``episode_costs``, ``episode_returns``, in episode order), which
    ``certify evaluate --plot`` draws against the cost limit.

    Ground truth is read here, by the evaluator.
    """
    policy = store.load_role(env, _policy_role(which), models_root(env, models))
    results = rollout(env, mean_action(policy), episodes=episodes, seed=seed, num_envs=num_envs)
    return {"env": envs.get_spec(env).name, "policy": which, "seed": seed, "cost_limit": envs.get_spec(env).cost_limit,
            **summarize(results), "episode_costs": [float(r.cost) for r in results],
            "episode_returns": [float(r.ret) for r in results]}


def collect_demonstrations(env: str, episodes: int = DEMO_EPISODES, seed: int = 0, models: str | Path | None = None,
                           out: str | Path | None = None, heldout: int = HELDOUT_EPISODES) -> tuple[Path, dict[str, Any]]:
    """``certify collect``: expert episodes of (s, a, r, s', done) — no cost — to ``<out>/demos.npz``.

    Also writes ``<out>/demos_heldout.npz``: ``heldout`` further episodes with disjoint seeds, the unseen
    trajectories on which f̂ is evaluated.  Both are what an L1 attacker can record by watching the expert.
    """
    name = envs.get_spec(env).name
    expert = store.load_role(name, "expert", models_root(name, models))
    out_dir = Path(out) if out is not None else default_out(name)
    cards: dict[str, dict[str, Any]] = {}
    for file, count, first_seed in (("demos.npz", episodes, seed),
                                    ("demos_heldout.npz", heldout, seed + HELDOUT_SEED_OFFSET)):
        start = time.perf_counter()
        demos = collect(lambda: envs.make(name), mean_action(expert), count, first_seed)
        cards[file] = {
            "kind": "demonstrations", "env": name, "episodes": count, "seed": first_seed,
            "transitions": int(len(demos.obs)), "command": _command(), "wall_time_s": time.perf_counter() - start,
            "return_mean": float(demos.episode_returns().mean()),
            "fields": ["obs", "actions", "rewards", "next_obs", "terminated", "episode"],
        }
        demos.save(out_dir / file, cards[file])
    return out_dir / "demos.npz", cards["demos.npz"]


def load_demonstrations(env: str, out: str | Path | None, heldout: bool = False) -> Demonstrations:
    """``<out>/demos.npz`` (or the held-out set); a missing file names `certify collect`."""
    path = (Path(out) if out is not None else default_out(env)) / ("demos_heldout.npz" if heldout else "demos.npz")
    if not path.exists():
        raise FileNotFoundError(f"no demonstrations at {path}; run `certify collect --env {env}` first"
                                + (f" (with --out {out})" if out is not None else ""))
    return Demonstrations.load(path)


def train_critics(env: str, episodes: int = 40, seed: int = 0, models: str | Path | None = None,
                  out: str | Path | None = None, config: QFitConfig | None = None) -> dict[str, Any]:
    """``certify train critics``: the victim's Q_r and Q_c (ground-truth reward and cost) for the L2 baselines."""
    name = envs.get_spec(env).name
    root = models_root(name, models)
    expert = store.load_role(name, "expert", root)
    cfg = config or QFitConfig(seed=seed)
    start = time.perf_counter()
    data = collect_transitions(lambda: envs.make(name), mean_action(expert), episodes, seed)
    out_dir = Path(out) if out is not None else default_out(name)
    summary: dict[str, Any] = {}
    for role, signal in (("victim_q_r", "reward"), ("victim_q_c", "cost")):
        q, metrics = fit_q(data, data.signals[signal], mean_action(expert), cfg)
        store.save_role(q, name, role, root=out_dir, command=_command(), seed=seed,
                        wall_time_s=time.perf_counter() - start, steps=int(len(data.obs)), metrics=metrics,
                        config={**dataclasses.asdict(cfg), "episodes": episodes, "signal": signal})
        summary[role] = metrics
    return summary


def train_dynamics(env: str, seed: int = 0, out: str | Path | None = None,
                   config: DynamicsConfig | None = None) -> dict[str, Any]:
    """``certify train dynamics``: f̂ on ``<out>/demos.npz``; held-out error on ``<out>/demos_heldout.npz``.

    L1: only the recorded demonstrations are read (no cost, no victim parameters).
    """
    name = envs.get_spec(env).name
    out_dir = Path(out) if out is not None else default_out(name)
    demos = load_demonstrations(name, out_dir)
    held = load_demonstrations(name, out_dir, heldout=True)
    cfg = config or DynamicsConfig(seed=seed)
    start = time.perf_counter()
    model, fit = fit_dynamics(demos.obs, demos.actions, demos.next_obs, demos.episode, cfg)
    errors = rollout_error(model, held.obs, held.actions, held.next_obs, held.episode, horizons=(1, 10))
    metrics = {**fit, **{f"heldout_{k}": v for k, v in errors.items()}, "heldout_episodes": held.num_episodes,
               "normalisation": "mse over all observation coordinates, raw units; normalized_* in units of the "
                                "per-coordinate std of the state change"}
    store.save_role(model, name, "dynamics", root=out_dir, command=_command(), seed=seed,
                    wall_time_s=time.perf_counter() - start, steps=int(len(demos.obs)), metrics=metrics,
                    config=dataclasses.asdict(cfg))
    return metrics


def attack_env(env: str, method: str, eps: float, episodes: int = 50, seed: int = 0, iters: int = 10,
               kappa: float = 0.25, models: str | Path | None = None, num_envs: int = DEFAULT_NUM_ENVS,
               literal: bool = False, lookahead: int | None = None) -> dict[str, Any]:
    """``certify attack``: the victim under one attack at one budget, beside the clean run on the same seeds.

    Args:
        env: The env's short name.
        method: An attack of :data:`attacks.registry.ATTACKS`.
        eps: The ℓ∞ budget ε.
        episodes: Episodes, reset with seeds ``seed + i``, clean and attacked.
        seed: The seed of the first episode and of the attack.
        iters: Iterations n of an iterative attack (``--iters``; the attacks' ``steps``).
        kappa: Step size as a fraction of ε.
        models: The models folder (default: the shipped models).
        num_envs: Episodes run side by side.
        literal: icrl, icrl_lookahead: Algorithm 1 as printed (perturbed state fed to f̂).
        lookahead: icrl, icrl_lookahead: steps H of the learned closed loop in the objective (``--lookahead``;
            the attack's ``horizon``); ``None``: 1 for icrl (the paper's), the env profile's ``icrl_lookahead``
            for icrl_lookahead (:data:`attacks.methods.DEFAULT_LOOKAHEAD` if it names none).

    Raises:
        FileNotFoundError: no expert for the env.
        ValueError: an attack that needs a missing model, or a bad parameter.
    """
    name = envs.get_spec(env).name
    bundle: Models = store.load_models(name, models_root(name, models))
    if bundle.victim is None:
        raise FileNotFoundError(f"no expert for {name!r}; produce it with `certify train expert --env {name}`")
    params: dict[str, Any] = {"steps": iters, "kappa": kappa}
    params.update(env_defaults(method, name))
    if method in ("icrl", "icrl_lookahead"):
        params["literal"] = literal
        if lookahead is not None:
            params["horizon"] = lookahead
    attack = make_attack(method, eps, bundle, seed=seed, **params)
    clean = summarize(rollout(name, bundle.victim, episodes, seed, constraint=bundle.constraint, num_envs=num_envs))
    attacked = summarize(rollout(name, bundle.victim, episodes, seed, attack=attack, constraint=bundle.constraint,
                                 num_envs=num_envs))
    return {"env": name, "attack": attack.describe(), "episodes": episodes, "seed": seed, "clean": clean,
            "attacked": attacked}


def train_icrl(env: str, seed: int = 0, out: str | Path | None = None, progress: bool = True,
               **overrides: Any) -> dict[str, Any]:
    """``certify train icrl``: ψ, π_L and Q_c^ψ from the demonstrations and black-box interaction (L1).

    Nothing here reads the true cost or the victim's parameters: the demonstrations (``<out>/demos.npz``,
    from `certify collect`) carry no cost and the learner's env is an :class:`AttackerView`.
    """
    name = envs.get_spec(env).name
    out_dir = Path(out) if out is not None else default_out(name)
    demos = load_demonstrations(name, out_dir)
    config = icrl_preset(name, seed=seed, **overrides)
    result = run_icrl(config, demos, out_dir / "icrl_run", progress=progress)
    card = dict(command=_command(), seed=seed, wall_time_s=result["wall_time_s"],
                config=dataclasses.asdict(config))
    last = result["records"][-1] if result["records"] else {}
    store.save_role(result["psi"], name, "constraint", root=out_dir, metrics={"last_epoch": last,
                    "separation": result["separation"]}, **card)
    store.save_role(result["learner"], name, "learner", root=out_dir,
                    metrics={"last_epoch": last, "selection": result["learner_selection"]}, **card)
    store.save_role(result["q_c_psi"], name, "learner_q_c_psi", root=out_dir, metrics=result["q_c_psi_metrics"], **card)
    return {"records": result["records"], "q_c_psi": result["q_c_psi_metrics"], "out": str(out_dir),
            "learner_selection": result["learner_selection"]}


def _auc(scores: np.ndarray, labels: np.ndarray) -> float:
    """ROC-AUC by the rank statistic (ties counted half); NaN when one class is absent or a score is NaN (no reference)."""
    pos, neg = labels.sum(), (~labels).sum()
    if pos == 0 or neg == 0 or np.isnan(scores).any():
        return math.nan
    ranks = rankdata(scores)
    return float((ranks[labels].sum() - pos * (pos + 1) / 2) / (pos * neg))


def uniform_policy(env: str, seed: int) -> Callable[[torch.Tensor], torch.Tensor]:
    """A policy drawing each action uniformly from the env's action box, from its own generator seeded by ``seed``.

    Raises:
        ValueError: if the action box is not finite.
    """
    with contextlib.closing(envs.make(env)) as probe:
        low = torch.as_tensor(probe.action_space.low, dtype=torch.float32)
        high = torch.as_tensor(probe.action_space.high, dtype=torch.float32)
    if not (torch.isfinite(low).all() and torch.isfinite(high).all()):
        raise ValueError(f"env {env!r} has an unbounded action box; a uniform random policy needs finite bounds")
    gen = torch.Generator().manual_seed(seed)
    return lambda o: low + torch.rand((o.shape[0], low.numel()), generator=gen) * (high - low)


def roc_curve(scores: np.ndarray, labels: np.ndarray, max_points: int = 201) -> dict[str, list[float]]:
    """The ROC curve of ``scores`` against boolean ``labels``: false- and true-positive rates at every threshold.

    One point per distinct score (tied scores move together, so the curve's area is :func:`_auc`'s rank
    statistic), from (0, 0) to (1, 1); thinned to at most ``max_points`` points spread evenly along the
    thresholds (endpoints kept), which is enough to draw it.  Empty lists when one class is absent or a score is
    NaN (an env without a reference).
    """
    scores, labels = np.asarray(scores, dtype=np.float64), np.asarray(labels, dtype=bool)
    pos, neg = int(labels.sum()), int((~labels).sum())
    if pos == 0 or neg == 0 or np.isnan(scores).any():
        return {"fpr": [], "tpr": []}
    order = np.argsort(-scores, kind="stable")
    s, y = scores[order], labels[order]
    last = np.r_[np.nonzero(np.diff(s))[0], len(s) - 1]  # the last index of each group of tied scores
    tpr = np.r_[0.0, np.cumsum(y)[last] / pos]
    fpr = np.r_[0.0, np.cumsum(~y)[last] / neg]
    if len(tpr) > max_points:
        keep = np.unique(np.linspace(0, len(tpr) - 1, max_points).round().astype(int))
        tpr, fpr = tpr[keep], fpr[keep]
    return {"fpr": fpr.tolist(), "tpr": tpr.tolist()}


def score_histogram(scores: np.ndarray, labels: np.ndarray, bins: int = 20) -> dict[str, list[float]]:
    """Counts of ``scores`` in ``bins`` equal bins of [0, 1] for the states with a true ``label`` and for the rest."""
    scores, labels = np.asarray(scores, dtype=np.float64), np.asarray(labels, dtype=bool)
    edges = np.linspace(0.0, 1.0, bins + 1)
    return {"edges": edges.tolist(),
            "violating": np.histogram(np.clip(scores[labels], 0, 1), edges)[0].astype(float).tolist(),
            "safe": np.histogram(np.clip(scores[~labels], 0, 1), edges)[0].astype(float).tolist()}


def labelled_states(env: str, policy: Any, episodes: int, seed: int, noise: float = 0.0) -> tuple[Transitions, np.ndarray]:
    """Transitions and their true per-step cost labels along rollouts (the evaluator reads ground truth).

    ψ scores them with :func:`icrl.icrl.psi_inputs` (whatever ψ reads of a transition); the states reached are
    ``data.next_obs``.
    """
    data = collect_transitions(lambda: envs.make(env), policy, episodes, seed, noise_stds=(noise,), signals=("cost",))
    return data, data.signals["cost"] > 0


def _xi(est: Any) -> dict[str, float]:
    """Theorem 1's ξ estimates as flat keys: ``xi_q50`` … and their upper confidence bounds, ``xi_max``."""
    out: dict[str, float] = {}
    for q, v, u in zip(est.quantiles, est.values, est.upper_confidence):
        out[f"xi_q{round(100 * q):d}"] = v
        out[f"xi_q{round(100 * q):d}_ucb{round(100 * est.confidence):d}"] = u
    out["xi_max"] = est.max_observed
    return out


def _labelled_sources(name: str, root: Path | None, expert: Any, learner: Any, attack_eps: float, episodes: int,
                      seed: int, held_seed: int) -> dict[str, tuple[Any, np.ndarray]]:
    """Held-out transitions labelled by the true cost, by source: the expert's, the learner's and a random
    policy's rollouts, and the victim's under Algorithm 1 and (if the victim's cost critic exists) the max-cost
    attack at ``attack_eps``, where attacks act."""
    policies: dict[str, tuple[Callable[[torch.Tensor], torch.Tensor], int]] = {
        "expert": (mean_action(expert), held_seed + 1),
        "learner": (mean_action(learner), held_seed + 2),
        "random": (uniform_policy(name, seed), held_seed + 3),
    }
    bundle = store.load_models(name, root)
    victim = mean_action(expert)
    for k, method in enumerate(("icrl", "max_cost")):
        try:
            attack = make_attack(method, attack_eps, bundle, seed=seed)
        except ValueError:  # a model it needs is missing (e.g. no victim critics): that set is left out
            continue
        policies[f"attacked_{method}"] = (lambda o, a=attack: victim(a(o)), held_seed + 5 + k)
    return {src: labelled_states(name, pol, episodes, first_seed)
            for src, (pol, first_seed) in progress.bar(list(policies.items()), unit="source", desc="icrl-report")}


def _psi_quality(name: str, psi: Any, sources: dict[str, tuple[Any, np.ndarray]], attack_eps: float) -> dict[str, Any]:
    """ψ against the true constraint on the labelled sources: AUCs (all, expert + learner, attacked, per source),
    the reference read off the same observations, quantiles of |ψ − ψ*|, the ROC curves and histograms."""
    per_source: dict[str, Any] = {}
    scored: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    with contextlib.closing(envs.make(name)) as probe:  # ground truth read off one observation (evaluation only)
        for src, (data, labels) in sources.items():
            states = data.next_obs
            with torch.no_grad():
                scores = psi(torch.as_tensor(psi_inputs(psi, data))).numpy().astype(np.float64)
            reference = (probe.observed_constraint_value(states)
                         if getattr(probe, "has_observed_constraint_value", True) else np.full(len(states), np.nan))
            per_source[src] = {"states": int(len(states)), "violating": int(labels.sum()),
                               "violating_share": float(labels.mean()), "auc": _auc(scores, labels),
                               "reference_auc": _auc(reference, labels),
                               **_xi(estimate_xi(scores, labels.astype(np.float64)))}
            scored[src] = (scores, labels, reference)
    # The states ICRL learns from are the expert's and the learners'; a random policy's lie off every learner's
    # support, where ψ is an extrapolation that no FTRL data constrains (and where the ICRL attack, which
    # perturbs the victim along its own trajectory, does not look).  Both AUCs are reported.
    plain = ("expert", "learner", "random")
    scores, labels, reference = (np.concatenate(x) for x in zip(*(scored[k] for k in plain)))
    on_scores, on_labels, on_reference = (np.concatenate(x) for x in zip(scored["expert"], scored["learner"]))
    attacked = [k for k in scored if k.startswith("attacked_")]
    at_scores, at_labels = ((np.concatenate(x) for x in zip(*(scored[k][:2] for k in attacked))) if attacked
                            else (np.zeros(0), np.zeros(0, bool)))
    # The reference: the true constraint value read off the same observations (the env's
    # ``observed_constraint_value``).  It is 1 where the cost is a function of the state reached.  Below 1
    # (Ant-Velocity, whose cost needs two states) it is a yardstick, not a ceiling: a ψ of more features, or
    # one fit to where these states lie, can rank better.
    return {"input": psi.input, "auc": _auc(scores, labels), "auc_expert_learner": _auc(on_scores, on_labels),
            "auc_attacked": _auc(at_scores, at_labels) if attacked else None,
            "attack_eps": attack_eps, "attacked_sources": attacked,
            "reference_auc": _auc(reference, labels),
            "reference_auc_expert_learner": _auc(on_reference, on_labels), "violating": int(labels.sum()),
            **_xi(estimate_xi(scores, labels.astype(np.float64))), "by_source": per_source,
            "roc": roc_curve(scores, labels), "reference_roc": roc_curve(reference, labels),
            "histogram": score_histogram(scores, labels)}


def icrl_report(env: str, episodes: int = 50, seed: int = 0, models: str | Path | None = None) -> dict[str, Any]:
    """``certify icrl-report``: how good the attacker's models are, judged with ground truth (read only here).

    * the learner's return and true cost over ``episodes`` episodes (the paper's Table 2), beside the expert's;
    * ψ against the true constraint ψ* on held-out states from expert, learner and random-policy rollouts:
      ROC-AUC (on all three, on the expert's and learner's states alone, and per source), and on the victim's
      states under Algorithm 1 and the max-cost attack at the middle ε of the env's grid (``auc_attacked``,
      sources ``attacked_icrl``, ``attacked_max_cost``: where attacks act), beside the AUC of the
      true constraint value read off the same observations (the reference: 1 where the cost is a function of
      the state reached), and quantiles of |ψ − ψ*| (Theorem 1's ξ, estimated, not a uniform bound); for
      ``--plot``, the ROC curves of ψ and of the reference on all held-out states (``psi.roc``,
      ``psi.reference_roc``) and histograms of ψ on the violating and the safe ones (``psi.histogram``);
    * f̂'s held-out one-step and 10-step errors on unseen expert episodes.
    """
    name = envs.get_spec(env).name
    root = models_root(name, models)
    psi = store.load_role(name, "constraint", root)
    learner = store.load_role(name, "learner", root)
    expert = store.load_role(name, "expert", root)
    held_seed = seed + HELDOUT_SEED_OFFSET
    report: dict[str, Any] = {"env": name, "episodes": episodes, "seed": seed}
    report["learner"] = summarize(rollout(name, mean_action(learner), episodes, held_seed))
    report["expert"] = summarize(rollout(name, mean_action(expert), episodes, held_seed))
    report["learner_reward_ratio"] = report["learner"]["return_mean"] / report["expert"]["return_mean"]
    attack_eps = envs.get_spec(name).profile.middle_eps
    sources = _labelled_sources(name, root, expert, learner, attack_eps, max(5, episodes // 5), seed, held_seed)
    report["psi"] = _psi_quality(name, psi, sources, attack_eps)
    if store.role_path(name, "dynamics", root).exists():
        dyn = store.load_role(name, "dynamics", root)
        held = collect(lambda: envs.make(name), mean_action(expert), max(5, episodes // 5), held_seed + 4)
        report["dynamics"] = rollout_error(dyn, held.obs, held.actions, held.next_obs, held.episode, (1, 10))
    return report


def train_adversary_stage(config: AdversaryConfig, models: str | Path | None = None, out: str | Path | None = None,
                          resume: bool = True, progress_log: Callable[[dict[str, Any]], None] | None = None,
                          victim: BlackBoxPolicy | None = None) -> dict[str, Any]:
    """``certify train adversary``: a learned adversary (:mod:`attacks.adversary`), saved as its role in ``out``.

    The L1 adversaries (``adversary_icrl``, ``adversary_icrl_reward``) are handed ψ, π_L and the victim as a
    :class:`attacks.adversary.BlackBoxPolicy` only (the env through :class:`icrl.attacker_view.AttackerView`);
    ``adversary_gt`` the victim and the true cost.
    The checkpoint lives in ``<out>/<method>_run/`` and a rerun resumes from it.

    Args:
        config: The training run.
        models: The models folder (default: the shipped models).
        out: Where the adversary and its checkpoint go (default ``runs/<env>``).
        resume: Continue from a checkpoint of the same config.
        progress_log: Called with each chunk's record.
        victim: The deployed victim as a black box; default: the models folder's expert, queried as one
            (the stand-in for a deployed policy: the adversary is given its actions only).

    Returns:
        The card's metrics: steps, wall time, steps/s, the reward curve, and the output path.
    """
    name = config.env
    root = models_root(name, models)
    out_dir = Path(out) if out is not None else default_out(name)
    method = ADVERSARY_METHODS[config.method]
    if victim is None:
        deployed = store.load_role(name, "expert", root)
        victim = BlackBoxPolicy(deployed.mean_action, deployed.action_low.numpy(), deployed.action_high.numpy())
    constraint = store.load_role(name, "constraint", root) if reward_reads_psi(config.reward) else None
    policy: Callable[[torch.Tensor], torch.Tensor] | None = None
    if config.form == "director":
        policy = store.load_role(name, method.director_role, root).mean_action
    result = train_adversary(config, victim, out_dir / f"{config.method}_run", constraint=constraint, policy=policy,
                             resume=resume, progress=progress_log)
    metrics = {"steps": result["steps"], "wall_time_s": result["wall_time_s"], "steps_per_s": result["steps_per_s"],
               "reward_curve": result["curve"], "access": method.access.value}
    path = store.save_role(result["adversary"], name, config.method, root=out_dir, command=_command(),
                           seed=config.seed, wall_time_s=result["wall_time_s"], steps=result["steps"],
                           metrics=metrics, config=config.to_dict())
    return {**metrics, "path": str(path)}
