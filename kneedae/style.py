"""What every figure shares: the colour-blind-safe palette, the smallest text, axis labels with units,
the title text of what differs from the preset, and saving a figure atomically in a chosen format.

Data only (it imports :mod:`kneedae.parameters` and :mod:`kneedae.schema`, and matplotlib when a figure is
saved), so that every layer that draws a figure (the paper's studies, the sweep, :mod:`kneedae.plots`) can
use it.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .errors import OptionError
from .files import replacing
from .parameters import Parameters, preset
from .schema import field_of

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

#: Okabe & Ito's colour-blind-safe palette (black first).
PALETTE = ("#000000", "#E69F00", "#0072B2", "#009E73", "#CC79A7", "#D55E00", "#56B4E9", "#F0E442")
#: One colour per solution method, in every figure (work-precision, fits, comparisons, studies): fixed, so that
#: IDAS is the same colour in every figure and every run.
METHOD_COLOURS = {"generalized-alpha": PALETTE[2], "hht": PALETTE[1], "newmark": PALETTE[3],
                  "newmark-linearised": PALETTE[4], "idas": PALETTE[5], "reference": PALETTE[0]}
#: Marker of digitised points in every figure: hollow, above the profile lines, in a colour no line has.
POINTS_STYLE: dict[str, Any] = {"marker": "o", "ms": 3.5, "mfc": "white", "mew": 0.9, "ls": "none", "zorder": 6}
POINTS_COLOUR = PALETTE[6]


def method_colour(method: str) -> str:
    """The colour of a solution method (:data:`METHOD_COLOURS`); a method it does not know is grey."""
    return METHOD_COLOURS.get(method, "#777777")


#: The formats a figure can be written in: raster PNG, or vector SVG and PDF.
FORMATS = ("png", "svg", "pdf")
#: The smallest text of any figure, in points at the saved size.
MIN_FONT_PT = 8.0
#: Resolution of raster figures (dots per inch).
DPI = 150
#: The animation's frames per second and playback speed (simulated s per s of video), here so that the
#: command line can name them without importing matplotlib.
ANIMATION_FPS = 25.0
ANIMATION_SPEED = 0.05

#: Short names of the keys a title shows most often (others are shown by their dotted key).
SHORT_NAMES = {"friction.mu": "mu", "body.mass": "body mass", "load.peak": "load peak", "load.shape": "load shape",
               "initial.flexion_deg": "initial flexion", "gravity.vector": "gravity",
               "load.direction": "load direction", "simulation.t_end": "t_end", "simulation.dt": "dt"}

#: Axis labels of the trajectory's columns, with their units (``force_<name>`` and ``length_<name>`` apart).
COLUMN_LABELS = {
    "t": "time (s)", "flexion_deg": "flexion angle (deg)", "alpha": "alpha (rad)", "x0": "x0 (m)",
    "y0": "y0 (m)", "xc": "xc, femoral contact point (m)", "xc_tibia": "xc', tibial contact point (m)",
    "contact_force": "contact force (N)", "friction_force": "friction force along t (N)",
    "slip_velocity": "slip velocity (m/s)", "load": "external load (N)", "body_mass": "body mass (kg)",
    "pf_contact_force": "patellofemoral contact force (N)", "tendon_force": "patellar tendon force (N)",
    "quadriceps_force": "quadriceps force (N)", "tendon_ratio": "tendon / quadriceps force",
    "tendon_angle_deg": "patellar tendon angle (deg)", "moment_arm_mm": "tendon moment arm (mm)",
}


def column_label(column: str) -> str:
    """The axis label, with its unit, of a ``trajectory.csv`` column (``force_MC`` -> ``MC force (N)``)."""
    if column.startswith("force_"):
        return f"{column[6:]} force (N)"
    if column.startswith("length_"):
        return f"{column[7:]} length (m)"
    return COLUMN_LABELS.get(column, column)


def style_axes(ax: Axes, grid: bool = True) -> None:
    """The palette as the axes' colour cycle (local to these axes: no global matplotlib state) and a light grid."""
    ax.set_prop_cycle(color=list(PALETTE))
    if grid:
        ax.grid(alpha=0.3)


def direction_arrows(ax: Axes, x: Any, y: Any, n: int = 6, colour: str = "k") -> list:
    """Arrow heads along the curve (x, y) at ``n`` evenly spaced samples, pointing the way time runs, so that
    loading and unloading are told apart on a curve against flexion.

    Returns
    -------
    list of Annotation
        The arrows (none for a curve of fewer than 3 points).
    """
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if len(x) < 3:
        return []
    arrows = []
    for i in np.linspace(0, len(x) - 2, n + 2)[1:-1].astype(int):
        j = min(i + max(1, len(x) // 200), len(x) - 1)  # a short chord: the arrow follows the curve
        if x[j] == x[i] and y[j] == y[i]:
            continue
        arrows.append(ax.annotate("", xy=(float(x[j]), float(y[j])), xytext=(float(x[i]), float(y[i])),
                                  arrowprops={"arrowstyle": "-|>", "color": colour, "lw": 0, "mutation_scale": 14,
                                              "shrinkA": 0, "shrinkB": 0}))
    return arrows


def direction_handle() -> Any:
    """The legend entry of :func:`direction_arrows`."""
    from matplotlib.lines import Line2D

    return Line2D([], [], ls="none", marker=r"$\rightarrow$", ms=12, color="k", label="direction of time")


def _flat(data: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in data.items():
        if isinstance(value, Mapping):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def differences(params: Parameters, base: Parameters | None = None) -> list[tuple[str, Any]]:
    """The dotted keys whose values differ from ``base`` (default: the ``paper`` preset), in file order.

    A key that ``base`` lacks (a ligament of one's own) counts as different; one that ``params`` lacks (a
    ligament removed) is given with the value None.
    """
    mine, theirs = _flat(params.data), _flat((base or preset()).data)
    changed = [(k, v) for k, v in mine.items() if theirs.get(k, None) != v]
    return changed + [(k, None) for k in theirs if k not in mine]


def _unit(key: str, params: Parameters) -> str:
    """The unit of ``key``'s value in ``params``: of its ligament's law where it depends on it (a stiffness is
    N/m^2 for the quadratic law, N per unit strain for Blankevoort's)."""
    field = field_of(key)
    unit = "" if field is None or field.unit in ("1", "") or field.unit.startswith("m^(") else field.unit
    parts = key.split(".")
    if " or " in unit and parts[0] == "ligaments" and len(parts) == 3:
        try:
            law = params[f"ligaments.{parts[1]}.law"]
        except KeyError:
            return unit
        for option in unit.split(" or "):
            text, _, tag = option.rpartition(" (")
            if tag.rstrip(")") == law:
                return text
    return unit


def _show(key: str, value: Any, params: Parameters) -> str:
    name = SHORT_NAMES.get(key, key)
    if value is None:
        return f"no {key}"
    unit = _unit(key, params)
    unit = f" {unit}" if unit else ""
    if key == "load.table" or (key.startswith("muscles.") and key.endswith(".table")):  # rows (a file's, once read)
        what = "tabulated load" if key == "load.table" else f"muscle {key.split('.')[1]}'s tabulated force"
        return f"{what} of {len(value)} rows" if isinstance(value, list) else f"{what} from {value}"
    if isinstance(value, list) and value and isinstance(value[0], list):  # digitised points
        return f"{key.split('.')[0]} from {len(value)} digitised points"
    if isinstance(value, list):
        shown = [f"{v:g}" if isinstance(v, float) else str(v) for v in value]
        text = "[" + ", ".join(shown if len(shown) <= 4 else [*shown[:3], "..."]) + "]"
    elif isinstance(value, float):
        text = f"{value:g}"
    else:
        text = str(value)
    return f"{name} = {text}{unit}"


def describe_differences(params: Parameters, base: Parameters | None = None, limit: int = 3) -> str:
    """What differs from the preset, for a title: ``mu = 0.02, body mass = 90 kg``.

    Parameters
    ----------
    params : Parameters
    base : Parameters, optional
        Default: the ``paper`` preset; for a set with a ``[patella]`` table, the ``patella`` preset.
    limit : int, default 3
        Differences shown with their values; the others are named without them (``also changed: load
        peak, initial flexion``), so that no changed key is hidden.

    Returns
    -------
    str
        ``paper preset`` (``patella preset``) when nothing differs from the default base.
    """
    same = "paper preset"
    if base is None and params.has_patella:  # the patella's table and muscle are the patella preset's, not changes
        base, same = preset("patella"), "patella preset"
    base = base or preset()
    items, seen = [], set()
    fitted = {section for section in ("femur", "tibia") if f"{section}.points" in params}
    for key, value in differences(params, base):
        parts = key.split(".")
        if parts[0] in fitted and parts[1] in ("profile", "domain"):
            continue  # fitted to the points: the points are the difference
        if parts[0] == "ligaments" and len(parts) == 3 and (value is None or parts[1] not in base.ligament_names):
            if parts[1] not in seen:  # a ligament added or removed whole: one item, not one per key
                seen.add(parts[1])
                items.append(f"ligament {parts[1]} {'removed' if value is None else 'added'}")
            continue
        if key in ("load.shape", "load.peak", "load.duration", "load.direction") and params["load.shape"] == "table":
            continue  # a table's own rows are its load: "tabulated load of N rows" says it
        if parts[0] == "muscles" and len(parts) == 3 and parts[2] in ("shape", "peak", "onset", "duration") and \
                f"muscles.{parts[1]}.shape" in params and params[f"muscles.{parts[1]}.shape"] == "table":
            continue  # likewise a muscle's table
        items.append(_show(key, value, params))
    if not items:
        return same
    # Beyond ``limit`` the values give way to the keys' names alone: a title never hides a changed key.
    rest = [item.split(" = ")[0] for item in items[limit:]]
    return ", ".join(items[:limit]) + (f"; also changed: {', '.join(rest)}" if rest else "")


def set_title(ax: Axes, text: str) -> None:
    """``text`` as ``ax``'s title, broken into lines that fit the figure's width (a long title is wrapped, never
    cut at the figure's edge)."""
    import re
    import textwrap

    title = ax.set_title(text)
    figure = ax.get_figure(root=True)
    width_pt = 504.0 if figure is None else float(figure.get_figwidth()) * 72
    per_line = max(20, int(width_pt / (0.6 * float(title.get_fontsize()))))  # a character is about 0.6 em wide
    # a key, its value and its unit stay on one line (no break in "body mass = 90 kg" but after "mass")
    tied = re.sub(r"(\d) (?=[^\s\d])", "\\1\u00a0", text.replace(" = ", "\u00a0=\u00a0"))
    lines = textwrap.wrap(tied, per_line, break_on_hyphens=False)
    title.set_text("\n".join(lines).replace("\u00a0", " ") or text)


def figure_axes(ax: Any, shape: tuple[int, ...], figsize: tuple[float, float], **subplots: Any) -> tuple[Figure, Any]:
    """The figure and axes a plot function draws into.

    ``ax`` None: a new figure of ``figsize``, its axes ``fig.subplots(**subplots)``. Otherwise the caller's
    axes (the figure returned is theirs): one Axes for a figure of one panel (``shape`` ``()``), or as many
    Axes as ``shape`` holds, in any nesting, returned as an array of that shape.
    """
    from matplotlib.figure import Figure

    if ax is None:
        fig = Figure(figsize=figsize, layout="constrained")
        return fig, fig.subplots(**subplots)
    flat = [ax] if not isinstance(ax, (list, tuple, np.ndarray)) else list(np.asarray(ax, dtype=object).ravel())
    needed = int(np.prod(shape)) if shape else 1
    if len(flat) != needed:
        raise OptionError(f"ax: this figure draws into {needed} axes, got {len(flat)}")
    fig = flat[0].get_figure(root=True) if hasattr(flat[0], "get_figure") else flat[0].figure
    if not shape:
        return fig, flat[0]
    out = np.empty(needed, dtype=object)
    out[:] = flat
    return fig, out.reshape(shape)


def check_format(fmt: str) -> str:
    """``fmt`` if it is one of :data:`FORMATS`, else :class:`~kneedae.OptionError` naming it."""
    if fmt not in FORMATS:
        raise OptionError(f"format {fmt!r}: unknown; choose one of {', '.join(FORMATS)}")
    return fmt


def figure_path(path: str | Path, fmt: str | None = None) -> Path:
    """``path`` with the suffix of ``fmt`` (its own suffix when ``fmt`` is None): names stay, formats change."""
    path = Path(path)
    return path if fmt is None else path.with_suffix("." + check_format(fmt))


def finish_figure(fig: Figure, path: str | Path | None, fmt: str | None = None) -> Figure:
    """``fig``, written first to ``path`` by :func:`save_figure` when a path is given: the ending of every
    ``plot_*`` function, which returns its figure whether or not it writes it."""
    if path is not None:
        save_figure(fig, path, fmt)
    return fig


def save_figure(fig: Figure, path: str | Path, fmt: str | None = None, dpi: float = DPI) -> Path:
    """Write ``fig`` to ``path`` (its suffix replaced by ``fmt`` when given, its folder created if needed),
    atomically.

    The figure goes to a new temporary file in the target folder first (:func:`kneedae.files.replacing`),
    renamed over ``path`` only when complete, so a failed or interrupted write never leaves a file that
    looks finished.

    Returns
    -------
    Path
        The file written.
    """
    target = figure_path(path, fmt)
    kind = check_format(target.suffix.lstrip(".").lower() or "png")
    target.parent.mkdir(parents=True, exist_ok=True)  # as Solution.save makes its folder
    with replacing(target, sync=False) as handle:
        fig.savefig(handle, format=kind, dpi=dpi)
    return target
