"""Figures of the virtual clinical tests: force against translation with the published laxities, and the
passive path's ligament strains against flexion."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from matplotlib.figure import Figure

from ..style import save_figure, style_axes
from .laxity import DrawerResult, PassiveResult, published


def plot_drawer(result: DrawerResult, path: str | Path | None = None, fmt: str | None = None,
                intact: DrawerResult | None = None) -> Figure:
    """Left: drawer force against the tibia's translation at each flexion. Right: total AP laxity at +- the
    force against flexion, with the published values (Markolf 1978 intact; with ``intact``, the increase of
    this knee over it beside Markolf 1984's ACL-deficient increase)."""
    fig = Figure(figsize=(11, 4.5), layout="constrained")
    left, right = fig.subplots(1, 2)
    for curve in result.curves:
        if curve.base is None:
            continue
        pts = curve.points()
        left.plot([curve.translation_mm(p) for p in pts], [p.force for p in pts], label=f"{curve.flexion_deg:g} deg")
    left.set_xlabel("tibial translation along the plateau (mm, anterior > 0)")
    left.set_ylabel("drawer force (N, anterior > 0)")
    left.set_title("drawer test: force against translation")
    if left.get_legend_handles_labels()[0]:  # a flexion the model cannot hold draws no curve
        left.legend(fontsize=8)
    style_axes(left)
    force = result.curves[0].force if result.curves else 0.0
    data = published()
    if intact is None:
        model = [(c.flexion_deg, c.total_mm) for c in result.curves if c.total_mm is not None]
        rows = [r for r in data if r["quantity"] == "total_laxity"]
        label, ylabel = "model, total laxity", f"total AP laxity at +-{force:g} N (mm)"
    else:
        by_flexion = {c.flexion_deg: c.total_mm for c in intact.curves}
        model = []
        for c in result.curves:
            before = by_flexion.get(c.flexion_deg)
            if c.total_mm is not None and before is not None:
                model.append((c.flexion_deg, c.total_mm - before))
        rows = [r for r in data if r["quantity"] == "total_laxity_increase"]
        label, ylabel = "model, increase over intact", f"increase of total AP laxity at +-{force:g} N (mm)"
    if model:
        right.plot(*zip(*sorted(model)), "o-", label=label)
    for source in sorted({r["source"] for r in rows}):
        mine = [r for r in rows if r["source"] == source]
        right.errorbar([r["flexion_deg"] for r in mine], [r["value_mm"] for r in mine],
                       yerr=[r["uncertainty_mm"] for r in mine], fmt="s", capsize=3,
                       label=f"{_short(source)} ({mine[0]['force_N']:g} N)")
    right.set_xlabel("flexion (deg)")
    right.set_ylabel(ylabel)
    right.set_title("laxity against flexion, with published values" if intact is None else
                    "laxity increase over the intact knee")
    right.legend(fontsize=7, loc="best")
    style_axes(right)
    return _finish(fig, path, fmt)


def _short(source: str) -> str:
    """``Markolf et al. 1978`` from a reference's first author and year (or its first words)."""
    year = re.search(r"\b(19|20)\d\d\b", source)
    first = source.split(",")[0].split()[0]
    return f"{first} et al. {year.group(0)}" if year else source.split(",")[0]


def plot_passive(result: PassiveResult, path: str | Path | None = None, fmt: str | None = None) -> Figure:
    """Ligament strain and force, and the tibia's translation and holding moment, against flexion."""
    fig = Figure(figsize=(11, 7.5), layout="constrained")
    axes = fig.subplots(2, 2)
    names = result.model.output_names
    flexion = [p.flexion_deg for p in result.points]
    for m in result.model.ligaments:
        i, j = names.index(f"strain_{m}"), names.index(f"force_{m}")
        axes[0, 0].plot(flexion, [100 * p.y[i] for p in result.points], label=m)
        axes[0, 1].plot(flexion, [p.y[j] for p in result.points], label=m)
    axes[0, 0].set_ylabel("strain (%)")
    axes[0, 0].set_title("ligament strain against flexion (no load)")
    axes[0, 1].set_ylabel("force (N)")
    axes[0, 1].set_title("ligament force against flexion")
    from .laxity import rows

    header, table = rows(result.model, result.params, result.points)
    k = header.index("position_mm")
    axes[1, 0].plot(flexion, [r[k] for r in table])
    axes[1, 0].set_ylabel("reference point along the plateau (mm, anterior > 0)")
    axes[1, 0].set_title("the tibia's path")
    axes[1, 1].plot(flexion, [p.moment for p in result.points], label="holding moment (N m)")
    axes[1, 1].plot(flexion, [p.N / 100 for p in result.points], label="contact force / 100 (N)")
    axes[1, 1].set_title("holding moment and contact force")
    for ax in axes.ravel():
        ax.set_xlabel("flexion (deg)")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
        style_axes(ax)
    return _finish(fig, path, fmt)


def _finish(fig: Figure, path: Any, fmt: str | None) -> Figure:
    if path is not None:
        save_figure(fig, path, fmt)
    return fig
