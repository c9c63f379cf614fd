"""Pictures of the commands' results (matplotlib, headless Agg backend): PNG by default, SVG by the path's extension.

Each function takes the result dict a command prints with ``--json`` and writes one figure; none runs a
model, so each is cheap to call and to test.  The path is checked before the command's work
(:func:`check_plot_path`) and the picture is written atomically (a temporary file in the same folder, then
renamed), so an error leaves no half-written file.

=====================================  ==========================================================================
function                               picture
=====================================  ==========================================================================
:func:`plot_certificates` (``bound``)  certified rise, Lemma forms, worst found and cap against ε, one panel per T
:func:`plot_budget` (``budget``)       certified rise against ε, the target C and each certificate's ε* marked
:func:`plot_icrl_report`               ψ on held-out states split by the true constraint; ROC curves of ψ and of
(``icrl-report``)                      the reference
:func:`plot_evaluation` (``evaluate``) cost per episode against the cost limit
=====================================  ==========================================================================
"""

from __future__ import annotations

import io
import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from certify.certifier import CERTIFIERS
from icrl.rl.artifacts import atomic_write_bytes

__all__ = ["PLOT_FORMATS", "check_plot_path", "plot_certificates", "plot_budget", "plot_icrl_report",
           "plot_evaluation"]

#: File extensions accepted, and the matplotlib format each writes.
PLOT_FORMATS = {".png": "png", ".svg": "svg"}


def check_plot_path(path: str | os.PathLike[str]) -> Path:
    """Refuse, before any work, a path whose extension or folder cannot take the picture.

    Raises:
        ValueError: an extension other than ``.png``/``.svg``, or a missing or read-only folder.
    """
    p = Path(path)
    if p.suffix.lower() not in PLOT_FORMATS:
        raise ValueError(f"--plot {p}: use a .png or .svg file name (e.g. --plot {p.with_suffix('.png').name})")
    if not p.parent.exists() or not p.parent.is_dir():
        raise ValueError(f"--plot {p}: the folder {p.parent} does not exist; create it first")
    if not os.access(p.parent, os.W_OK):
        raise ValueError(f"--plot {p}: the folder {p.parent} is not writable")
    return p


def _draw(path: str | os.PathLike[str], ncols: int, draw: Callable[[Any, list[Any]], None],
          width: float = 4.6, height: float = 3.6) -> Path:
    """Make a 1 × ``ncols`` figure, let ``draw(fig, axes)`` fill it, and write it atomically to ``path``."""
    import matplotlib  # local: a heavy import, deferred until a plot is asked for

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    p = check_plot_path(path)
    fig, axes = plt.subplots(1, ncols, figsize=(width * ncols, height), squeeze=False)
    try:
        draw(fig, list(axes[0]))
        fig.tight_layout()
        buffer = io.BytesIO()
        fig.savefig(buffer, format=PLOT_FORMATS[p.suffix.lower()])
    finally:
        plt.close(fig)
    atomic_write_bytes(p, buffer.getvalue())
    mask = os.umask(0)  # the temporary file was private (0600); give the picture the usual permissions
    os.umask(mask)
    os.chmod(p, 0o666 & ~mask)
    return p


def _positive(x: Any) -> bool:
    return x is not None and math.isfinite(float(x)) and float(x) > 0


# -- certify bound ---------------------------------------------------------------------------------------------
def plot_certificates(report: dict[str, Any], path: str | os.PathLike[str]) -> Path:
    """Every episodic certifier's rise (:data:`certify.certifier.CERTIFIERS`), the worst rise found and the cap
    against ε.

    One panel per horizon of ``report`` (the output of :func:`certify.app.analysis.bound_report`), log-log axes;
    non-positive or infinite values are left out (a log axis cannot show them).  With a ``population`` (``certify
    bound --target-cost``), one more panel per horizon: the CDF across the initial states of the propagation's
    certificate and of the rise found (:func:`_draw_population`).
    """
    horizons = report["horizons"]
    population = report.get("population")
    style = {key: (*row.style, row.label) for key, row in CERTIFIERS.items() if not row.one_step}

    def draw(_fig: Any, axes: list[Any]) -> None:
        for ax, T in zip(axes, horizons):
            rows = [c for c in report["certificates"] if c["horizon"] == T]
            for method, (color, ls, label) in style.items():
                pts = [(c["eps"], c["certified_rise"]) for c in rows
                       if c["method"] == method and _positive(c["certified_rise"])]
                if pts:
                    ax.plot(*zip(*pts), ls, color=color, marker="o", ms=3, label=label)
            found = sorted({(c["eps"], c["observed_rise_model"]) for c in rows
                            if c["method"] == "trivial" and _positive(c["observed_rise_model"])})
            if found:
                ax.plot(*zip(*found), "-", color="C2", marker="s", ms=3, label="worst found on f̂")
            ax.set_xscale("log")
            ax.set_yscale("log")
            cap = max((c["trivial_cap"] for c in rows), default=1.0)
            ax.set_ylim(top=cap * 3)
            ax.set_title(f"{report['env']}, T = {T}")
            ax.set_xlabel("ε (ℓ∞ per step)")
            ax.set_ylabel("rise of Σψ")
        axes[0].legend(fontsize=7, loc="lower right")
        if population:
            for ax, T in zip(axes[len(horizons):], horizons):
                _draw_population(ax, [p for p in population if p["horizon"] == T], f"{report['env']}, T = {T}")

    return _draw(path, len(horizons) * (2 if population else 1), draw, width=4.2)


def _draw_population(ax: Any, entries: list[dict[str, Any]], title: str, method: str = "propagation") -> None:
    """The empirical CDF across initial states of ``method``'s certificate (solid) and of the rise found
    (dashed), one colour per ε, with the target C as a vertical line."""
    rows = [p for p in entries if p["method"] == method]
    for i, p in enumerate(rows):
        for key, ls in (("certified", "-"), ("found", "--")):
            v = np.sort([x for x in p["per_state"][key] if _positive(x)])  # a rise ≤ 0 sits left of the axis
            n, below = len(p["per_state"][key]), len(p["per_state"][key]) - v.size
            if v.size:
                ax.step(np.r_[v[0], v], (below + np.arange(v.size + 1)) / n, ls, where="post", color=f"C{i}",
                        label=f"{key}, ε = {p['eps']:g}")
    if rows:
        ax.axvline(rows[0]["target"], color="k", ls=":", lw=1, label=f"C = {rows[0]['target']:g}")
    ax.set_xscale("log")
    ax.set_ylim(0, 1.02)
    ax.set_title(f"{title}: across initial states")
    ax.set_xlabel("rise of Σψ")
    ax.set_ylabel("share of initial states ≤ x")
    ax.legend(fontsize=7, loc="upper left")


# -- certify budget --------------------------------------------------------------------------------------------
def plot_budget(report: dict[str, Any], path: str | os.PathLike[str]) -> Path:
    """The certified rise of Σψ against ε, with the target C and each certificate's ε*(C) marked.

    From ``report`` (the output of :func:`certify.app.analysis.budget_report`), for the certifiers of
    :data:`certify.certifier.CERTIFIERS`: a searched certificate (the propagation) at the budgets its bisection
    evaluated (the worst over the initial states it propagated: every state where the certificate is ≤ C, the
    first chunk of states above C where it is not), the closed-form ones (Lemma 3) as ``K·ε`` (linear in ε, drawn
    across the same range), the trivial cap (the largest over the states), C as a horizontal line,
    ε* of each certificate as a vertical line (left out when 0 or infinite), and with ``--verify`` the worst
    rise the sequence attack found on f̂ at ε*/2, ε*, 2ε* and ε_found(C).  Log-log axes.
    """
    target = float(report["target_increase"])
    searched = {key: sorted((e["eps"], e["certified_rise"]) for e in report[f"{key}_search"].get("evaluations", [])
                            if _positive(e["eps"]) and _positive(e["certified_rise"]))
                for key in CERTIFIERS if f"{key}_search" in report}
    evals = [p for pts in searched.values() for p in pts]
    stars = {k: v for k, v in report["eps_star"].items() if _positive(v)}
    verify_rows = [row for rows in report.get("verify", {}).values() if isinstance(rows, list) for row in rows]
    eps_found = report.get("eps_found")
    xs = [e for e, _ in evals] + list(stars.values()) + [r["eps"] for r in verify_rows]
    xs += [eps_found] if _positive(eps_found) else []
    lo, hi = (min(xs) / 3, max(xs) * 3) if xs else (1e-4, 1.0)
    cap = max(report["trivial_cap"])
    colors = {key: row.style[0] for key, row in CERTIFIERS.items()}

    def draw(_fig: Any, axes: list[Any]) -> None:
        ax = axes[0]
        for key, pts in searched.items():
            if pts:
                ax.plot(*zip(*pts), CERTIFIERS[key].style[1], color=colors[key], marker="o", ms=3,
                        label=f"{CERTIFIERS[key].label}, worst state")
        grid = np.geomspace(lo, hi, 50)
        for key, slope in report["slopes"].items():
            if key in CERTIFIERS and _positive(slope):
                ax.plot(grid, slope * grid, CERTIFIERS[key].style[1], color=colors[key],
                        label=f"{CERTIFIERS[key].label} (K·ε)")
        ax.axhline(cap, color=CERTIFIERS["trivial"].style[0], ls="--", lw=1, label=f"trivial cap {cap:.3g}")
        ax.axhline(target, color="k", lw=1.2, label=f"target C = {target:g}")
        for key, e in stars.items():
            ax.axvline(e, color=colors.get(key, "k"), ls="-.", lw=1, label=f"ε* {key} = {e:.3g}")
        if verify_rows:
            ax.plot([r["eps"] for r in verify_rows], [max(r["rise_model"], 1e-300) for r in verify_rows], "s",
                    color="C2", ms=4, label="found on f̂ at ε*/2, ε*, 2ε*")
        if _positive(eps_found):
            ax.axvline(eps_found, color="C2", ls="--", lw=1, label=f"ε_found = {eps_found:.3g}")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlim(lo, hi)
        ax.set_ylim(top=max(cap, target) * 3)
        ax.set_title(f"{report['env']}: budget for a rise of {target:g} over T = {report['horizon']}")
        ax.set_xlabel("ε (ℓ∞ per step)")
        ax.set_ylabel("certified rise of Σψ")
        ax.legend(fontsize=7, loc="lower right")

    return _draw(path, 1, draw, width=6.4, height=4.4)


# -- certify icrl-report ---------------------------------------------------------------------------------------
def plot_icrl_report(report: dict[str, Any], path: str | os.PathLike[str]) -> Path:
    """ψ against the true constraint on the held-out states, and the ROC curves of ψ and of the reference.

    Left: histograms of ψ on the held-out states where the true constraint holds (cost 1) and where it does
    not (each normalised to its own count, so the two shapes compare whatever the class balance).  Right:
    the ROC curve of ψ as a detector of the true constraint, beside that of the true constraint value read
    off the observations (the reference).  From ``report["psi"]`` (:func:`certify.app.pipeline.icrl_report`).
    """
    psi = report["psi"]
    hist = psi["histogram"]
    edges = np.asarray(hist["edges"], dtype=float)

    def draw(_fig: Any, axes: list[Any]) -> None:
        left, right = axes
        width = np.diff(edges)
        for key, color, label in (("safe", "C0", "constraint false (cost 0)"),
                                  ("violating", "C3", "constraint true (cost 1)")):
            counts = np.asarray(hist[key], dtype=float)
            total = counts.sum()
            if total > 0:
                left.bar(edges[:-1], counts / total, width=width, align="edge", alpha=0.55, color=color,
                         label=f"{label}, {int(total)} states")
        left.set_xlim(0, 1)
        left.set_xlabel("ψ(s)")
        left.set_ylabel("share of the states")
        left.set_title(f"{report['env']}: ψ on held-out states")
        left.legend(fontsize=7)
        for key, color, label, auc in (("roc", "C0", "ψ", psi["auc"]),
                                       ("reference_roc", "0.4", "reference (true rule)", psi["reference_auc"])):
            curve = psi.get(key) or {"fpr": [], "tpr": []}
            if curve["fpr"]:
                right.plot(curve["fpr"], curve["tpr"], color=color, lw=1.6, label=f"{label}, AUC {auc:.3f}")
        right.plot([0, 1], [0, 1], ":", color="0.6", label="chance")
        right.set_xlim(-0.02, 1.02)  # a margin, so a curve along the axes (AUC 1) stays visible
        right.set_ylim(-0.02, 1.02)
        right.set_xlabel("false-positive rate")
        right.set_ylabel("true-positive rate")
        right.set_title("ROC against the true constraint")
        right.legend(fontsize=7, loc="lower right")

    return _draw(path, 2, draw)


# -- certify evaluate ------------------------------------------------------------------------------------------
def plot_evaluation(report: dict[str, Any], path: str | os.PathLike[str]) -> Path:
    """The ground-truth cost of each episode against the env's cost limit (violating episodes in red).

    From ``report`` (:func:`certify.app.pipeline.evaluate_policy`): ``episode_costs`` and ``cost_limit``.

    Raises:
        ValueError: a report without per-episode costs.
    """
    if not report.get("episode_costs"):
        raise ValueError("the evaluation report has no per-episode costs ('episode_costs'); re-run certify evaluate")
    costs = np.asarray(report["episode_costs"], dtype=float)
    limit = float(report["cost_limit"])

    def draw(_fig: Any, axes: list[Any]) -> None:
        ax = axes[0]
        episodes = np.arange(len(costs))
        over = costs > limit
        ax.bar(episodes[~over], costs[~over], color="C0", label="within the limit")
        if over.any():
            ax.bar(episodes[over], costs[over], color="C3", label=f"over the limit ({int(over.sum())})")
        ax.axhline(limit, color="k", ls="--", lw=1.2, label=f"cost limit {limit:g}")
        ax.set_xlabel("episode")
        ax.set_ylabel("episode cost (ground truth)")
        rate = float(report.get("violation_rate", over.mean()))
        ax.set_title(f"{report['env']}, {report.get('policy', 'policy')}: violation rate {100 * rate:.0f}%")
        ax.legend(fontsize=7)

    return _draw(path, 1, draw, width=6.0)
