"""Pictures of the certification reports (matplotlib, headless): PNG by default, SVG by the path's extension."""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

__all__ = ["check_plot_path", "plot_certificates"]

_FORMATS = {".png": "png", ".svg": "svg"}


def check_plot_path(path: str | os.PathLike[str]) -> Path:
    """Refuse, before any work, a path whose extension or folder cannot take the picture."""
    p = Path(path)
    if p.suffix.lower() not in _FORMATS:
        raise ValueError(f"--plot {p}: use a .png or .svg file name")
    if not p.parent.exists() or not p.parent.is_dir():
        raise ValueError(f"--plot {p}: the folder {p.parent} does not exist; create it first")
    if not os.access(p.parent, os.W_OK):
        raise ValueError(f"--plot {p}: the folder {p.parent} is not writable")
    return p


def plot_certificates(report: dict[str, Any], path: str | os.PathLike[str]) -> Path:
    """Certified rise (propagation, capped), the Lipschitz forms, the worst rise found and the cap against ε.

    One panel per horizon of ``report`` (the output of :func:`certify.analysis.bound_report`), log-log axes.
    """
    import matplotlib  # local: a heavy import, deferred until a plot is asked for

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    p = check_plot_path(path)
    horizons = report["horizons"]
    fig, axes = plt.subplots(1, len(horizons), figsize=(4.2 * len(horizons), 3.6), squeeze=False)
    style = {"propagation": ("C0", "-", "certified (propagation, capped)"),
             "lemma3_sound": ("C3", ":", "Lemma 3, sound"), "lemma3_paper": ("C1", ":", "Lemma 3, as stated"),
             "trivial": ("0.5", "--", "trivial cap")}
    for ax, T in zip(axes[0], horizons):
        rows = [c for c in report["certificates"] if c["horizon"] == T]
        for method, (color, ls, label) in style.items():
            pts = [(c["eps"], c["certified_rise"]) for c in rows if c["method"] == method
                   and c["certified_rise"] is not None and math.isfinite(c["certified_rise"]) and c["certified_rise"] > 0]
            if pts:
                ax.plot(*zip(*pts), ls, color=color, marker="o", ms=3, label=label)
        found = sorted({(c["eps"], c["observed_rise_model"]) for c in rows if c["method"] == "trivial"})
        if found:
            ax.plot(*zip(*found), "-", color="C2", marker="s", ms=3, label="worst found on f̂")
        ax.set_xscale("log")
        ax.set_yscale("log")
        cap = max((c["trivial_cap"] for c in rows), default=1.0)
        ax.set_ylim(top=cap * 3)
        ax.set_title(f"{report['env']}, T = {T}")
        ax.set_xlabel("ε (ℓ∞ per step)")
        ax.set_ylabel("rise of Σψ")
    axes[0][0].legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(p, format=_FORMATS[p.suffix.lower()])
    plt.close(fig)
    return p
