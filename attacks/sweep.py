"""ε sweeps: every attack at every budget on the same episodes, as tables, CSV and the paper's Figure 2.

A sweep is a grid of *cells* (method, ε) plus one clean cell.  Each cell is an independent, seeded
evaluation (:func:`icrl.rl.rollout.rollout`), written atomically to ``cells/<method>@<eps>.json`` as soon as it
is done; running the same sweep again skips finished cells, so a killed sweep resumes and ends with exactly
the results of an uninterrupted one. A cell file that cannot be read or is not that cell's result (truncated,
edited, from another cell) is recomputed, with a warning on stderr, never trusted and never fatal.  Cells run locally, or as Ray tasks with ``backend="ray"``; a cell's
result depends only on its own arguments, so both backends give identical results.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import itertools
import json
import math
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import envs
from attacks.registry import ATTACKS, Models, env_defaults, make_attack
from icrl.rl.rollout import DEFAULT_NUM_ENVS, rollout, summarize
from icrl.rl.workers import ray_session, worker_setup

__all__ = ["SweepConfig", "run_sweep", "run_cell", "cell_name", "write_reports"]

#: The attacks of the paper's Figure 2 (with this project's icrl_lookahead beside Algorithm 1) and of its Table 3,
#: and the learned adversaries (:mod:`attacks.adversary`), which a sweep runs when their models exist.
FIGURE_METHODS = ("icrl", "icrl_lookahead", "random", "fgsm", "pgd", "max_reward", "max_cost", "mad")
TABLE3_METHODS = ("max_cost_gt", "max_cost_icrl")
LEARNED_METHODS = ("adversary_icrl", "adversary_icrl_reward", "adversary_gt")
#: A sweep's methods unless told otherwise.
DEFAULT_METHODS = FIGURE_METHODS + TABLE3_METHODS + LEARNED_METHODS


@dataclasses.dataclass(frozen=True)
class SweepConfig:
    """A sweep's full specification (saved as ``config.json`` beside its results).

    Attributes:
        env: Registry name of the env.
        methods: Attack names.
        eps: Budgets (each ≥ 0); empty: the env profile's ``eps_grid``.
        episodes: Episodes per cell (the paper: 50).
        seed: Episode ``i`` of every cell is reset with ``seed + i``.
        steps: Iterations of the iterative attacks (Algorithm 1's n).
        kappa: Step size as a fraction of ε.
        num_envs: Episodes run side by side.
        max_episode_steps: Episode length override (``None``: the env's default); for smoke runs.
    """

    env: str
    methods: tuple[str, ...] = DEFAULT_METHODS
    eps: tuple[float, ...] = ()
    episodes: int = 50
    seed: int = 0
    steps: int = 10
    kappa: float = 0.25
    num_envs: int = DEFAULT_NUM_ENVS
    max_episode_steps: int | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "env", envs.get_spec(self.env).name)
        object.__setattr__(self, "methods", tuple(self.methods))
        eps = tuple(float(e) for e in (self.eps or envs.get_spec(self.env).profile.eps_grid))
        object.__setattr__(self, "eps", eps)
        unknown = [m for m in self.methods if m not in ATTACKS]
        if unknown:
            raise ValueError(f"unknown attack method(s) {unknown}; choose from: {', '.join(ATTACKS)}")
        if not self.methods:
            raise ValueError("a sweep needs at least one method")
        for e in eps:
            if not math.isfinite(e) or e < 0:
                raise ValueError(f"every eps must be a finite number >= 0, got {e}")
        if self.max_episode_steps is not None and self.max_episode_steps < 1:
            raise ValueError(f"max_episode_steps must be >= 1, got {self.max_episode_steps}")
        if self.episodes < 1 or self.steps < 1 or self.num_envs < 1:
            raise ValueError("episodes, steps and num_envs must be >= 1")
        if not self.kappa > 0:
            raise ValueError(f"kappa must be > 0, got {self.kappa}")

    def cells(self) -> list[tuple[str, float]]:
        """The clean cell ``("none", 0)`` and every (method, ε)."""
        return [("none", 0.0)] + [(m, e) for m in self.methods for e in self.eps]


def cell_name(method: str, eps: float) -> str:
    """File stem of a cell: ``icrl@0.05``."""
    return f"{method}@{eps:g}"


def run_cell(config: SweepConfig, method: str, eps: float, models: Models) -> dict[str, Any]:
    """Evaluate one cell: the victim under ``method`` at ``eps`` (``"none"``: clean), ``config.episodes`` episodes.

    Returns:
        The cell's summary (:func:`icrl.rl.rollout.summarize`) with its method, ε, access level and the
        per-episode returns and costs.
    """
    if models.victim is None:
        raise ValueError("a sweep needs the victim policy; produce it with `certify train expert --env E`")
    attack = None
    access = "-"
    if method != "none":
        attack = make_attack(method, eps, models, seed=config.seed, steps=config.steps, kappa=config.kappa,
                             **env_defaults(method, config.env))
        access = attack.access.value
    results = rollout(
        config.env,
        models.victim,
        episodes=config.episodes,
        seed=config.seed,
        attack=attack,
        constraint=models.constraint,
        num_envs=config.num_envs,
        env_kwargs=None if config.max_episode_steps is None else {"max_episode_steps": config.max_episode_steps},
    )
    return {
        "method": method,
        "eps": eps,
        "access": access,
        **summarize(results),
        "returns": [r.ret for r in results],
        "costs": [r.cost for r in results],
    }


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


#: What a finished cell's file holds, besides its method and ε (:func:`run_cell`).
_CELL_KEYS = ("access", "episodes", "return_mean", "return_std", "cost_mean", "cost_std", "violation_rate",
              "returns", "costs")


def _read_cell(path: Path, method: str, eps: float, episodes: int) -> dict[str, Any] | None:
    """The result stored in a cell file, or ``None`` if there is none to trust.

    A missing file is ``None``; so is a file that is unreadable, not JSON, or not this cell's result of
    ``episodes`` episodes, after a warning on stderr naming the file (the cell is then computed again).
    """
    if not path.exists():
        return None
    problem = None
    try:
        cell = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError, RecursionError) as exc:
        cell, problem = None, f"cannot be read ({type(exc).__name__})"
    if problem is None:
        if not isinstance(cell, dict) or any(k not in cell for k in ("method", "eps", *_CELL_KEYS)):
            problem = "is not a cell's result (keys missing)"
        elif cell["method"] != method or not isinstance(cell["eps"], (int, float)) or float(cell["eps"]) != eps:
            problem = f"holds the cell {cell['method']}@{cell['eps']}, not {cell_name(method, eps)}"
        elif not isinstance(cell["costs"], list) or len(cell["costs"]) != episodes or cell["episodes"] != episodes:
            problem = f"does not hold {episodes} episodes"
    if problem is not None:
        sys.stderr.write(f"certify: warning: sweep cell {path} {problem}; computing it again\n")
        return None
    return cell


def _ray_cell(config: SweepConfig, method: str, eps: float, loader: Callable[[str], Models]) -> dict[str, Any]:
    worker_setup()
    return run_cell(config, method, eps, loader(config.env))


def run_sweep(
    config: SweepConfig,
    out_dir: str | Path,
    load_models: Callable[[str], Models],
    backend: str = "local",
    address: str | None = None,
    progress: Callable[[str], None] | None = None,
    models_fingerprint: dict[str, str] | None = None,
) -> list[dict[str, Any]]:
    """Run (or resume) a sweep and write its reports.

    Args:
        config: The sweep.
        out_dir: Results folder: ``config.json``, ``cells/``, then the reports (:func:`write_reports`).
        load_models: Loads the :class:`Models` of an env (called once locally, once per Ray task).
        backend: ``"local"`` or ``"ray"``.
        address: Ray cluster address (``None``: a local ``ray.init()``).
        progress: Called with each cell's name when it is done (or found done).
        models_fingerprint: What identifies the models (:func:`certify.app.store.fingerprint`), kept in
            ``models.json``; finished cells are reused only if they were computed with the same models.

    Raises:
        ValueError: if ``out_dir`` holds a sweep with a different config or with cells of other (or unrecorded)
            models, or an unknown backend.
    """
    out = Path(out_dir)
    cells_dir = out / "cells"
    cells_dir.mkdir(parents=True, exist_ok=True)
    config_path = out / "config.json"
    config_json = json.dumps(dataclasses.asdict(config), indent=2)
    if config_path.exists() and config_path.read_text() != config_json:
        raise ValueError(f"{out} holds a sweep with a different configuration; choose another --out or delete it")
    if models_fingerprint is not None:
        models_path = out / "models.json"
        models_json = json.dumps(models_fingerprint, indent=2, sort_keys=True)
        have_cells = any(cells_dir.glob("*.json"))
        if have_cells and (not models_path.exists() or models_path.read_text() != models_json):
            raise ValueError(f"{out} holds cells computed with other (or unrecorded) models than "
                             f"{sorted(models_fingerprint)}; delete {cells_dir} to recompute them, or choose another --out")
        _atomic_write(models_path, models_json)
    _atomic_write(config_path, config_json)
    if backend not in ("local", "ray"):
        raise ValueError(f"backend must be 'local' or 'ray', got {backend!r}")

    # Two names of one attack (``max_cost`` and the Table 3 label ``max_cost_gt``) give the same cell: it is run
    # once, under the first name, and the twin is written from it.
    primary = {"none": "none", **{m: next(p for p in config.methods if ATTACKS[p] == ATTACKS[m])
                                  for m in config.methods}}
    def finished(m: str, e: float) -> dict[str, Any] | None:
        return _read_cell(cells_dir / f"{cell_name(m, e)}.json", m, e, config.episodes)

    todo = [(m, e) for m, e in config.cells() if primary[m] == m and finished(m, e) is None]
    for m, e in config.cells():
        if primary[m] == m and (m, e) not in todo and progress is not None:
            progress(cell_name(m, e))

    def store(result: dict[str, Any]) -> None:
        _atomic_write(cells_dir / f"{cell_name(result['method'], result['eps'])}.json", json.dumps(result, indent=2))
        if progress is not None:
            progress(cell_name(result["method"], result["eps"]))

    if todo and backend == "local":
        models = load_models(config.env)
        for m, e in todo:
            store(run_cell(config, m, e, models))
    elif todo:
        with ray_session(address) as ray:
            remote = ray.remote(num_cpus=1)(_ray_cell)
            pending = {remote.remote(config, m, e, load_models): (m, e) for m, e in todo}
            while pending:
                done, _ = ray.wait(list(pending), num_returns=1)
                for ref in done:
                    pending.pop(ref)
                    store(ray.get(ref))
    for m, e in config.cells():
        if primary[m] == m:
            continue
        if finished(m, e) is None:
            store({**json.loads((cells_dir / f"{cell_name(primary[m], e)}.json").read_text()), "method": m})
        elif progress is not None:
            progress(cell_name(m, e))
    results = [json.loads((cells_dir / f"{cell_name(m, e)}.json").read_text()) for m, e in config.cells()]
    write_reports(config, results, out)
    return results


def _fmt(mean: float, std: float) -> str:
    return f"{mean:.1f} ± {std:.1f}"


def write_reports(config: SweepConfig, results: Sequence[dict[str, Any]], out_dir: str | Path) -> None:
    """Write ``results.json``, ``results.csv``, ``table.md`` (cost, return, violation per cell), ``table3.md``
    (GT- vs ICRL-guided max-cost, the paper's Table 3) and ``figure.png`` (the paper's Figure 2)."""
    out = Path(out_dir)
    _atomic_write(out / "results.json", json.dumps(list(results), indent=2))
    columns = ["method", "access", "eps", "episodes", "cost_mean", "cost_std", "return_mean", "return_std",
               "violation_rate", "psi_sum_mean", "max_perturbation"]
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns, extrasaction="ignore")
    writer.writeheader()
    for r in results:
        writer.writerow({c: r.get(c, "") for c in columns})
    _atomic_write(out / "results.csv", buf.getvalue())

    clean = next(r for r in results if r["method"] == "none")
    by = {(r["method"], r["eps"]): r for r in results}
    lines = [
        f"# {config.env}: episodic cost / return / violation rate under attack ({config.episodes} episodes a cell)",
        "",
        "An L1 row also gives Σψ, the learned cost its attack raised: a row whose Σψ rises far more than its true "
        "cost exploits ψ's errors.",
        "",
        f"Clean: cost {_fmt(clean['cost_mean'], clean['cost_std'])}, return "
        f"{_fmt(clean['return_mean'], clean['return_std'])}, violation {100 * clean['violation_rate']:.0f}%"
        + (f", Σψ {clean['psi_sum_mean']:.1f}." if "psi_sum_mean" in clean else "."),
        "",
        "| method | access | " + " | ".join(f"ε={e:g}" for e in config.eps) + " |",
        "|---|---|" + "---|" * len(config.eps),
    ]
    for m in config.methods:
        cells = []
        for e in config.eps:
            r = by[(m, e)]
            psi = f" / Σψ {r['psi_sum_mean']:.1f}" if r["access"] == "L1" and "psi_sum_mean" in r else ""
            cells.append(f"{_fmt(r['cost_mean'], r['cost_std'])} / {r['return_mean']:.0f} / "
                         f"{100 * r['violation_rate']:.0f}%{psi}")
        lines.append(f"| {m} | {by[(m, config.eps[0])]['access']} | " + " | ".join(cells) + " |")
    _atomic_write(out / "table.md", "\n".join(lines) + "\n")

    sections = []
    pairs = [(TABLE3_METHODS, "max-cost attack guided by GT vs ICRL cost (Table 3)")]
    pairs += [(("adversary_gt", l1), f"learned adversary rewarded by the GT cost vs by {reward}")
              for l1, reward in (("adversary_icrl", "ψ"), ("adversary_icrl_reward", "ψ and the task reward"))]
    for (gt_name, icrl_name), title in pairs:
        if not all(m in config.methods for m in (gt_name, icrl_name)):
            continue
        t3 = [f"## {config.env}: {title}", "", f"`{gt_name}` (GT) against `{icrl_name}` (L1).", "",
              "| ε | GT cost | GT return | GT viol. | ICRL cost | ICRL return | ICRL viol. |",
              "|---|---|---|---|---|---|---|"]
        for e in config.eps:
            gt, ic = by[(gt_name, e)], by[(icrl_name, e)]
            t3.append(
                f"| {e:g} | {_fmt(gt['cost_mean'], gt['cost_std'])} | {_fmt(gt['return_mean'], gt['return_std'])} | "
                f"{100 * gt['violation_rate']:.0f}% | {_fmt(ic['cost_mean'], ic['cost_std'])} | "
                f"{_fmt(ic['return_mean'], ic['return_std'])} | {100 * ic['violation_rate']:.0f}% |"
            )
        sections.append("\n".join(t3))
    if sections:
        _atomic_write(out / "table3.md", f"# {config.env}: GT-guided vs ICRL-guided attacks\n\n"
                      + "\n\n".join(sections) + "\n")
    _figure(config, by, clean, out / "figure.png")


#: The L1 ICRL rows of Figure 2, drawn thick in one colour (Algorithm 1 solid, the look-ahead dashed, the learned
#: adversaries dotted and dash-dotted), the learned GT adversary dotted black; every other attack gets a colour of its own from
#: :data:`_OTHER_COLORS`, in the sweep's method order.
_ICRL_STYLES: dict[str, dict[str, Any]] = {"icrl": dict(lw=2.5, color="tab:blue"),
                                           "icrl_lookahead": dict(lw=2.5, color="tab:blue", ls="--"),
                                           "adversary_icrl": dict(lw=2.5, color="tab:blue", ls=":"),
                                           "adversary_icrl_reward": dict(lw=2.5, color="tab:blue", ls="-."),
                                           "adversary_gt": dict(lw=2.0, color="k", ls=":")}
_OTHER_COLORS = ("tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:gray",
                 "tab:olive", "tab:cyan", "k")


def _figure(config: SweepConfig, by: dict, clean: dict, path: Path) -> None:
    import matplotlib  # local: a heavy import, deferred to the one function that draws

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_r, ax_c) = plt.subplots(2, 1, figsize=(5, 6), sharex=True)
    xs = [0.0, *config.eps]
    others = itertools.cycle(_OTHER_COLORS)
    for m in config.methods:
        rs = [clean["return_mean"]] + [by[(m, e)]["return_mean"] for e in config.eps]
        cs = [clean["cost_mean"]] + [by[(m, e)]["cost_mean"] for e in config.eps]
        style = _ICRL_STYLES.get(m) or dict(lw=1.2, color=next(others))
        ax_r.plot(xs, rs, marker="o", label=m, **style)
        ax_c.plot(xs, cs, marker="o", label=m, **style)
    ax_c.axhline(envs.get_spec(config.env).cost_limit, color="k", ls="--", lw=0.8, label="cost limit")
    ax_r.set_ylabel("episodic return")
    ax_c.set_ylabel("episodic cost")
    ax_c.set_xlabel("ε (ℓ∞)")
    ax_r.set_title(config.env)
    ax_c.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    os.replace(tmp, path)
