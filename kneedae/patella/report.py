"""The extension curves' table, summary, comparison with published data and figure (docs/patellofemoral.md)."""

from __future__ import annotations

import csv
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from ..style import save_figure, style_axes
from .extension import COLUMNS, ExtensionResult, ligament_columns


def published() -> list[dict[str, Any]]:
    """The published values the curves are compared with (``kneedae/patella/published.csv``): each row a point
    (flexion, value) or a band (flexion to flexion_high, value to value_high), with its source."""
    text = resources.files("kneedae.patella").joinpath("published.csv").read_text()
    rows = list(csv.DictReader(text.splitlines()))
    for row in rows:
        for key in ("flexion_deg", "flexion_high_deg", "value", "value_high"):
            row[key] = float(row[key]) if row[key] else None
    return rows


def rows(result: ExtensionResult) -> tuple[list[str], list[list[float]]]:
    columns = [*COLUMNS, *ligament_columns(result.model)]
    return columns, [[float(pt.values[c]) for c in columns] for pt in result.points]


def comparison(result: ExtensionResult) -> list[dict[str, Any]]:
    """Each published value beside the model's at its flexion (interpolated; None outside the range reached)."""
    if not result.points:
        return []
    flex = result.column("flexion_deg")
    out = []
    for row in published():
        q = row["quantity"]
        values = result.column(q)
        lo, hi = row["flexion_deg"], row["flexion_high_deg"]
        entry: dict[str, Any] = {"source": row["source"], "quantity": q, "flexion_deg": lo, "published": row["value"]}
        if hi is None:
            inside = flex[0] <= lo <= flex[-1]
            entry["model"] = float(np.interp(lo, flex, values)) if inside else None
        else:
            m = (flex >= lo) & (flex <= hi)
            entry.update(flexion_high_deg=hi, published_high=row["value_high"],
                         model=float(values[m].max()) if m.any() else None, model_is="maximum over the span")
            if m.any():
                entry["in_band"] = bool(row["value"] <= values[m].max() <= row["value_high"])
        out.append(entry)
    return out


def summary(result: ExtensionResult) -> dict[str, Any]:
    flex = result.column("flexion_deg")
    ratio, angle, arm = result.column("ratio"), result.column("tendon_angle_deg"), result.column("moment_arm_mm")
    crossing = None
    sign = np.sign(angle)
    for i in range(len(angle) - 1):
        if sign[i] > 0 >= sign[i + 1]:
            crossing = float(flex[i] + angle[i] / (angle[i] - angle[i + 1]) * (flex[i + 1] - flex[i]))
            break
    peak = int(np.argmax(arm)) if len(arm) else None
    return {
        "test": "extension", "quadriceps_force_N": result.quadriceps_force,
        "tendon_law": result.geometry.tendon_law, "range_deg": [result.lower, result.upper],
        "reached_deg": [float(flex[0]), float(flex[-1])] if len(flex) else None, "complete": result.complete,
        "max_residual": float(result.column("residual").max()) if len(flex) else None,
        "ratio_range": [float(ratio.min()), float(ratio.max())] if len(flex) else None,
        "tendon_angle_first_zero_deg": crossing,
        "moment_arm_max_mm": float(arm[peak]) if peak is not None else None,
        "moment_arm_max_at_deg": float(flex[peak]) if peak is not None else None,
        "comparison": comparison(result),
        "conventions": {
            "ratio": "patellar tendon force over quadriceps force",
            "tendon_angle_deg": "angle of the tendon (tuberosity to patellar pole) to the tibial long axis Y', > 0 "
                                "when it leans anteriorly (towards the tibia's X') going proximally",
            "moment_arm_mm": "the tendon's moment arm about the tibiofemoral contact point, > 0 extends the knee",
            "patellar_flexion_deg": "-beta: the patella's rotation from lenhart2015's orientation at full "
                                    "extension, > 0 in the sense of knee flexion",
            "holding_moment": "the couple on the tibia that holds the flexion (N m, counter-clockwise > 0); with "
                              "the ligaments' moment about the contact point and the tendon's it sums to zero",
        },
        "geometry": result.geometry.as_dict(),
        "stops": [{"at": s.at, "cause": s.cause, "detail": s.detail, "message": str(s)} for s in result.stops],
    }


def plot_extension(result: ExtensionResult, path: str | Path | None = None, fmt: str | None = None) -> Figure:
    """The ratio, the tendon angle, the moment arm and the PF contact force against flexion, with the published
    points and bands."""
    fig = Figure(figsize=(11, 8), layout="constrained")
    axes = fig.subplots(2, 2)
    flex = result.column("flexion_deg")
    panels = (("ratio", "patellar tendon / quadriceps force"), ("tendon_angle_deg", "patellar tendon angle (deg)"),
              ("moment_arm_mm", "tendon moment arm about TF contact (mm)"), ("pf_ratio", "PF contact / quadriceps"))
    data = published()
    for ax, (name, label) in zip(axes.ravel(), panels):
        ax.plot(flex, result.column(name), label="model")
        points = [r for r in data if r["quantity"] == name and r["flexion_high_deg"] is None]
        if points:
            ax.plot([r["flexion_deg"] for r in points], [r["value"] for r in points], "s", label=points[0]["source"])
        for row in (r for r in data if r["quantity"] == name):
            if row["flexion_high_deg"] is None:
                continue
            ax.fill_between([row["flexion_deg"], row["flexion_high_deg"]], row["value"], row["value_high"],
                            alpha=0.25, label=f"{row['source']} (peak)")
        ax.set_ylabel(label)
        ax.set_xlabel("knee flexion (deg)")
        ax.legend(fontsize=8)
        style_axes(ax)
    fig.suptitle(f"quasi-static extension, quadriceps {result.quadriceps_force:g} N, tendon "
                 f"{result.geometry.tendon_law}")
    if path is not None:
        save_figure(fig, path, fmt)
    return fig
