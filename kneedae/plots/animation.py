"""The animation of a run: ``kneedae animate RESULTS_DIR`` and ``kneedae simulate --animate``.

The tibia moves against the fixed femur; the ligaments are coloured by their force (colour bar in N);
the contact force is an arrow along the normal, scaled in N (the key gives the scale); the contact
points on both profiles are marked; beside it, flexion and N against time with a moving cursor. With the
patella, the patella moves on the fixed trochlea too: its profile and outline, the patellar tendon to the tibial
tuberosity, the quadriceps' line, and the patellofemoral contact force as an arrow on the same scale.

The geometry of every frame is rebuilt from the saved parameters (``summary.json``) and the saved
trajectory (``trajectory.csv``) through the model's geometry Functions, never restated here.

Frames. A run of duration D (s) played at ``speed`` (simulated seconds per second of video) at
``fps`` frames per second has ``frame_count(D, fps, speed) = ceil(D / speed * fps) + 1`` frames, at
t_k = t_0 + k speed / fps (the last at the run's end); each frame draws the saved state nearest its time
(the output grid, so every drawn state satisfies the constraints as the solver left them).

Writing. GIF through Pillow (which matplotlib depends on); MP4 through ``ffmpeg`` when it is on PATH.
The file is written in a private folder beside the target (created exclusively) and renamed when
complete, so a failed or interrupted render never leaves a file that looks finished.
"""

from __future__ import annotations

import csv
import json
import math
import shutil
import subprocess
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.cm import ScalarMappable
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from ..api import get_model
from ..errors import KneedaeError, OptionError, ParameterError, option
from ..files import replacing_path
from ..parameters import Parameters
from ..progress import Progress
from ..style import ANIMATION_FPS, ANIMATION_SPEED, PALETTE, column_label, describe_differences, style_axes
from .geometry import BONE, COLOURS, PATELLA_FILL, QUADRICEPS_SHOWN, patella_poses, profiles

#: Frames per second and playback speed (simulated s per s of video) of ``kneedae animate``.
DEFAULT_FPS, DEFAULT_SPEED = ANIMATION_FPS, ANIMATION_SPEED
#: The animation's file when ``--out`` is not given: MP4 with ffmpeg, else GIF.
DEFAULT_NAMES = {"mp4": "animation.mp4", "gif": "animation.gif"}
#: Colour map of the ligament forces (perceptually uniform, colour-blind safe).
FORCE_CMAP = "cividis"
FORCE_LEGEND = "#7f7c75"  # a middle colour of the map, for the legend's ligament
#: Size of a frame (inches) and its resolution: 960 x 480 pixels.
FRAME_SIZE, FRAME_DPI = (9.6, 4.8), 100
#: The most frames an animation has: over an hour of video at 25 fps; a GIF, whose frames are held in memory until
#: it is written (0.46 MB each), at most MAX_GIF_FRAMES.
MAX_FRAMES, MAX_GIF_FRAMES = 100_000, 5_000
#: The most frames per second of a GIF: its frame durations count hundredths of a second, and players slow shorter
#: ones down.
MAX_GIF_FPS = 50.0
#: Length (m) of the arrow of the largest contact force of the run.
ARROW_LENGTH = 0.025
#: Columns the animation reads, beside ``force_<name>`` of each ligament.
NEEDED = ("t", "flexion_deg", "alpha", "x0", "y0", "xc", "xc_tibia", "contact_force")
#: The patella's pose, contact abscissae and forces, which it reads too for a set with a ``[patella]`` table.
PATELLA_NEEDED = ("xp", "yp", "beta", "trochlea_abscissa", "patella_abscissa", "pf_contact_force", "tendon_force")


class AnimationError(KneedaeError):
    """A results folder that cannot be animated, or an animation that cannot be written (one line)."""


@dataclass(frozen=True)
class Recording:
    """A saved run: its parameters, its solver's name and its trajectory's columns (SI units)."""

    params: Parameters
    method: str
    columns: dict[str, np.ndarray]
    source: Path

    @property
    def t(self) -> np.ndarray:
        return self.columns["t"]


def _read_summary(folder: Path) -> dict[str, Any]:
    path = folder / "summary.json"
    try:
        summary = json.loads(path.read_text())
    except FileNotFoundError:
        raise AnimationError(f"{path}: not found; the parameters of the run are needed (write the folder with "
                             "kneedae simulate --out DIR)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise AnimationError(f"{path}: cannot be read ({err})") from None
    if not isinstance(summary, dict) or not isinstance(summary.get("parameters"), dict):
        raise AnimationError(f"{path}: holds no \"parameters\"; the run's parameters are needed to draw it")
    return summary


def _read_columns(path: Path) -> dict[str, np.ndarray]:
    try:
        with open(path, newline="") as handle:
            rows = list(csv.reader(handle))
    except FileNotFoundError:
        raise AnimationError(f"{path}: not found; the run's folder must be one written by kneedae simulate "
                             "--out DIR or Solution.save") from None
    except (OSError, UnicodeDecodeError, csv.Error) as err:
        raise AnimationError(f"{path}: cannot be read ({err})") from None
    if len(rows) < 2:
        raise AnimationError(f"{path}: no rows; nothing to animate")
    header = [name.strip() for name in rows[0]]
    try:
        table = np.array([[float(x) for x in row] for row in rows[1:] if row], dtype=float)
    except ValueError as err:
        raise AnimationError(f"{path}: not a table of numbers ({err})") from None
    if table.ndim != 2 or table.shape[1] != len(header):
        raise AnimationError(f"{path}: rows of unequal length")
    if not np.all(np.isfinite(table)):
        raise AnimationError(f"{path}: holds a non-finite number")
    return {name: table[:, k] for k, name in enumerate(header)}


def load_recording(folder: str | Path) -> Recording:
    """The run saved in ``folder`` by ``kneedae simulate --out`` (``summary.json`` and ``trajectory.csv``).

    Raises
    ------
    AnimationError
        One line naming the file and what is missing (a folder, a file, the parameters, a column).
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise AnimationError(f"RESULTS_DIR {str(folder)!r}: not a folder")
    summary = _read_summary(folder)
    try:
        params = Parameters(summary["parameters"])
    except ParameterError as err:
        raise AnimationError(f"{folder / 'summary.json'}: its parameters are not valid: {err}") from None
    path = folder / "trajectory.csv"
    columns = _read_columns(path)
    for name in NEEDED + tuple(f"force_{m}" for m in params.ligament_names) + \
            (PATELLA_NEEDED if params.has_patella else ()):
        if name not in columns:
            raise AnimationError(f"{path}: no column {name!r}, which the animation needs (columns: "
                                 f"{', '.join(columns)})")
    if np.any(np.diff(columns["t"]) <= 0):
        raise AnimationError(f"{path}: column 't' is not increasing")
    return Recording(params, str(summary.get("solver", "")), columns, path)


def frame_count(duration: float, fps: float = DEFAULT_FPS, speed: float = DEFAULT_SPEED) -> int:
    """Frames of an animation of ``duration`` s of simulated time: ``ceil(duration / speed * fps) + 1``.

    Parameters
    ----------
    duration : float
        Simulated time (s), >= 0.
    fps : float, default 25
        Frames per second of video, > 0.
    speed : float, default 0.05
        Simulated seconds per second of video, > 0 (0.05: 20 times slower than real time).
    """
    check_rates(fps, speed)
    return int(math.ceil(duration / speed * fps - 1e-9)) + 1


def check_rates(fps: float, speed: float) -> None:
    """OptionError unless both are positive and finite."""
    for name, value in (("fps", fps), ("speed", speed)):
        if not (math.isfinite(value) and value > 0):
            raise OptionError(f"{option(name, repr(value))}: must be a positive finite number")


def frame_rows(t: np.ndarray, fps: float = DEFAULT_FPS, speed: float = DEFAULT_SPEED) -> np.ndarray:
    """For each frame (:func:`frame_count`), the index of the saved row nearest its time; the first
    frame is the first row and the last frame the last row."""
    n = frame_count(float(t[-1] - t[0]), fps, speed)
    times = np.minimum(t[0] + np.arange(n) * speed / fps, t[-1])
    times[-1] = t[-1]
    right = np.clip(np.searchsorted(t, times), 1, len(t) - 1) if len(t) > 1 else np.zeros(n, dtype=int)
    if len(t) == 1:
        return right
    left = right - 1
    return np.where(np.abs(t[left] - times) <= np.abs(t[right] - times), left, right)


class KneeAnimation:
    """The figure of an animation and its frames: built once, each frame an update of the same artists.

    Parameters
    ----------
    recording : Recording
        The saved run (:func:`load_recording`).
    fps, speed : float
        As :func:`frame_count`.
    """

    def __init__(self, recording: Recording, fps: float = DEFAULT_FPS, speed: float = DEFAULT_SPEED):
        self.recording, self.fps, self.speed = recording, fps, speed
        self.rows = frame_rows(recording.t, fps, speed)
        self._geometry()
        self.figure = Figure(figsize=FRAME_SIZE, dpi=FRAME_DPI, layout="constrained")
        self._draw()

    @property
    def frames(self) -> int:
        return len(self.rows)

    def _geometry(self) -> None:
        """Every frame's points and directions, from the model's Functions, evaluated over all frames at once."""
        rec = self.recording
        model = self.model = get_model(rec.params)
        p = model.parameter_vector(rec.params)
        c, rows = rec.columns, self.rows
        patella = bool(model.structure.patella)
        q = np.vstack([c[name][rows] for name in ("x0", "y0", "alpha") + (("xp", "yp", "beta") if patella else ())])
        s = np.vstack([c[name][rows] for name in ("xc", "xc_tibia") + (("trochlea_abscissa", "patella_abscissa")
                                                                        if patella else ())])
        self.femur, tibia, self.depth = profiles(model, rec.params, p)
        band = np.hstack([tibia, (tibia - np.array([[0.0], [self.depth]]))[:, ::-1]])
        n, f = band.shape[1], len(rows)
        outline = np.array(model.to_fixed(np.repeat(q, n, axis=1), np.tile(band, f)))
        self.tibia_band = outline.reshape(2, f, n).transpose(1, 0, 2)  # (frames, 2, points)
        self.tibia_profile = self.tibia_band[:, :, : tibia.shape[1]]
        femoral, tibial, normal, _ = (np.array(x) for x in model.contact_geometry(q, s, p))
        self.contact_femur, self.contact_tibia, self.normal = femoral, tibial, normal
        k = len(model.ligaments)
        tib, fem = (np.array(x).reshape(2, f, k) for x in model.insertions(q, p))
        self.insertions = (tib, fem)
        self.forces = np.vstack([c[f"force_{m}"][rows] for m in model.ligaments])  # (ligaments, frames)
        self.N = c["contact_force"][rows]
        self.patella = patella_poses(model, rec.params, p, q, s) if patella else []
        self.Np = c["pf_contact_force"][rows] if patella else np.zeros(0)
        self.Ft = c["tendon_force"][rows] if patella else np.zeros(0)

    def _bounds(self) -> tuple[tuple[float, float], tuple[float, float]]:
        tib, fem = self.insertions
        xs = np.concatenate([self.tibia_band[:, 0].ravel(), tib[0].ravel(), fem[0].ravel()])
        ys = np.concatenate([self.tibia_band[:, 1].ravel(), tib[1].ravel(), fem[1].ravel()])
        lo = np.array([xs.min(), ys.min() - self.depth])
        hi = np.array([xs.max(), ys.max()])
        if self.patella:  # and the patella's parts, wherever they go
            extra = np.hstack([np.hstack([pz.trochlea, pz.bone, pz.tuberosity[:, None], *self._quadriceps(pz)])
                               for pz in self.patella])
            lo, hi = np.minimum(lo, extra.min(axis=1)), np.maximum(hi, extra.max(axis=1))
        pad = 0.08 * (hi - lo)
        return (lo[0] - pad[0], hi[0] + pad[0]), (lo[1] - pad[1], hi[1] + pad[1])

    def _draw(self) -> None:
        fig = self.figure
        grid = fig.add_gridspec(2, 2, width_ratios=[1.6, 1])
        ax = self.ax = fig.add_subplot(grid[:, 0])
        self._draw_knee(ax)
        self._draw_series(fig.add_subplot(grid[0, 1]), fig.add_subplot(grid[1, 1]))
        rec = self.recording
        fig.suptitle(f"{rec.method or 'run'}; {describe_differences(rec.params)}", fontsize=10)

    def _draw_knee(self, ax: Any) -> None:
        ax.fill_between(self.femur[0], self.femur[1], self.femur[1] - self.depth, color=BONE, lw=0, zorder=0)
        ax.plot(*self.femur, color=COLOURS["femur"], lw=2, label="femur (fixed)")
        self.tibia_fill = ax.fill(*self.tibia_band[0], color=BONE, lw=0, zorder=0)[0]
        (self.tibia_line,) = ax.plot(*self.tibia_profile[0], color=COLOURS["tibia"], lw=2, label="tibia")
        self.norm = Normalize(0.0, max(float(self.forces.max()), 1e-9))
        self.cmap = ScalarMappable(norm=self.norm, cmap=FORCE_CMAP)
        self.ligament_lines = [ax.plot([], [], lw=2.5, solid_capstyle="round")[0] for _ in self.model.ligaments]
        self.ligament_names = [ax.annotate(name, (0.0, 0.0), xytext=(4, 0), textcoords="offset points", fontsize=8,
                                           va="center", color=COLOURS["ligament"]) for name in self.model.ligaments]
        patella = bool(self.patella)
        (self.femur_point,) = ax.plot([], [], "o", color=COLOURS["contact"], ms=6, zorder=5,
                                      label="contact point, femur / trochlea" if patella else "contact point, femur")
        (self.tibia_point,) = ax.plot([], [], "o", color=COLOURS["contact"], mfc="none", ms=11, mew=1.5, zorder=5,
                                      label="contact point, tibia / patella" if patella else "contact point, tibia")
        peak = max(float(self.N.max()), float(self.Np.max(initial=0.0)), 1e-9)  # one scale for both contacts
        self.arrow = ax.quiver([0.0], [0.0], [0.0], [0.0], angles="xy", scale_units="xy", scale=peak / ARROW_LENGTH,
                               color=COLOURS["normal"], width=0.006, zorder=6)
        key = float(f"{peak / 2:.0e}") if peak >= 1 else peak / 2
        ax.quiverkey(self.arrow, 0.78, 0.06, key, f"contact force {key:g} N", labelpos="N", coordinates="axes",
                     fontproperties={"size": 8})
        self.patella_artists: list[Any] = []
        if self.patella:
            self._draw_patella(ax, peak)
        self.clock = ax.text(0.02, 0.97, "", transform=ax.transAxes, va="top", fontsize=9)
        xlim, ylim = self._bounds()
        ax.set_xlim(*xlim)
        ax.set_ylim(*ylim)
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel("X (m), fixed frame")
        ax.set_ylabel("Y (m), fixed frame")
        ax.grid(alpha=0.3)
        self.figure.colorbar(self.cmap, ax=ax, label="ligament force (N)", shrink=0.8, pad=0.01)
        handles = ax.get_legend_handles_labels()[0] + [
            Line2D([], [], color=FORCE_LEGEND, lw=2.5, label="ligament (colour: force)"),
            Line2D([], [], color=COLOURS["normal"], marker=r"$\rightarrow$", ms=12, ls="none",
                   label="contact forces N n, Np nt" if self.patella else "contact force N n")]
        if self.patella:  # beside the knee, whose view the patella's parts fill
            self.figure.legend(handles=handles, loc="outside left center", fontsize=8)
        else:
            ax.legend(handles=handles, loc="lower left", fontsize=8, framealpha=0.85)

    def _quadriceps(self, pz: Any) -> list[np.ndarray]:
        """The drawn part of each muscle on the patella: from its insertion towards its femoral point, (2, 2) each."""
        lines = pz.origins - pz.insertions
        tips = pz.insertions + QUADRICEPS_SHOWN * lines / np.linalg.norm(lines, axis=0)
        return [np.column_stack([pz.insertions[:, k], tips[:, k]]) for k in range(lines.shape[1])]

    def _draw_patella(self, ax: Any, peak: float) -> None:
        """The trochlea (fixed) and the artists of the patella that each frame moves."""
        first = self.patella[0]
        ax.plot(*first.trochlea, color=COLOURS["trochlea"], lw=1.4, ls=(0, (6, 1.5)), label="trochlea (fixed)")
        self.patella_fill = ax.fill(*first.bone, fc=PATELLA_FILL, ec=COLOURS["patella"], lw=0.8, zorder=1)[0]
        (self.patella_line,) = ax.plot(*first.surface, color=COLOURS["patella"], lw=2, label="patella")
        (self.tendon_line,) = ax.plot([], [], color=COLOURS["tendon"], lw=2.2, solid_capstyle="round",
                                      label="patellar tendon")
        self.quadriceps_lines = [ax.plot([], [], color=COLOURS["muscle"], lw=1.4, ls="--")[0]
                                 for _ in self._quadriceps(first)]
        if self.quadriceps_lines:
            self.quadriceps_lines[0].set_label("muscle on the patella, its line")
        (self.trochlea_point,) = ax.plot([], [], "o", color=COLOURS["contact"], ms=6, zorder=5)
        (self.patella_point,) = ax.plot([], [], "o", color=COLOURS["contact"], mfc="none", ms=11, mew=1.5, zorder=5)
        self.pf_arrow = ax.quiver([0.0], [0.0], [0.0], [0.0], angles="xy", scale_units="xy",
                                  scale=peak / ARROW_LENGTH, color=COLOURS["normal"], width=0.006, zorder=6)
        self.patella_artists = [self.patella_fill, self.patella_line, self.tendon_line, *self.quadriceps_lines,
                                self.trochlea_point, self.patella_point, self.pf_arrow]

    def _update_patella(self, k: int) -> None:
        pz = self.patella[k]
        self.patella_fill.set_xy(pz.bone.T)
        self.patella_line.set_data(*pz.surface)
        self.tendon_line.set_data(*np.column_stack([pz.pole, pz.tuberosity]))
        for line, part in zip(self.quadriceps_lines, self._quadriceps(pz)):
            line.set_data(*part)
        self.trochlea_point.set_data([pz.contact_trochlea[0]], [pz.contact_trochlea[1]])
        self.patella_point.set_data([pz.contact_patella[0]], [pz.contact_patella[1]])
        self.pf_arrow.set_offsets([pz.contact_trochlea])
        self.pf_arrow.set_UVC([self.Np[k] * pz.normal[0]], [self.Np[k] * pz.normal[1]])

    def _draw_series(self, top: Any, bottom: Any) -> None:
        c = self.recording.columns
        self.cursors, self.dots = [], []
        for ax, column, colour in ((top, "flexion_deg", PALETTE[0]), (bottom, "contact_force", PALETTE[2])):
            style_axes(ax)
            ax.plot(c["t"], c[column], color=colour, lw=1.2)
            self.cursors.append(ax.axvline(c["t"][0], color=PALETTE[5], lw=1))
            self.dots.append(ax.plot([], [], "o", color=PALETTE[5], ms=5)[0])
            ax.set_ylabel("tibiofemoral contact force (N)" if column == "contact_force" and self.patella
                          else column_label(column))
        top.tick_params(labelbottom=False)
        bottom.set_xlabel(column_label("t"))
        top.sharex(bottom)

    def update(self, k: int) -> None:
        """Draw frame ``k``: the saved state at row ``self.rows[k]``."""
        row = int(self.rows[k])
        c = self.recording.columns
        self.tibia_line.set_data(*self.tibia_profile[k])
        self.tibia_fill.set_xy(self.tibia_band[k].T)
        tib, fem = self.insertions
        for j, line in enumerate(self.ligament_lines):
            line.set_data([tib[0, k, j], fem[0, k, j]], [tib[1, k, j], fem[1, k, j]])
            line.set_color(self.cmap.to_rgba(self.forces[j, k]))
            self.ligament_names[j].xy = (tib[0, k, j], tib[1, k, j])  # named at its first insertion (the tibial)
        self.femur_point.set_data([self.contact_femur[0, k]], [self.contact_femur[1, k]])
        self.tibia_point.set_data([self.contact_tibia[0, k]], [self.contact_tibia[1, k]])
        self.arrow.set_offsets([self.contact_femur[:, k]])
        self.arrow.set_UVC([self.N[k] * self.normal[0, k]], [self.N[k] * self.normal[1, k]])
        t = float(c["t"][row])
        self.clock.set_text(f"t = {t:.4f} s   flexion {c['flexion_deg'][row]:.2f}°   N = {self.N[k]:.1f} N"
                            + (f"\nNp = {self.Np[k]:.1f} N   tendon {self.Ft[k]:.1f} N" if self.patella else ""))
        if self.patella:
            self._update_patella(k)
        for cursor, dot, column in zip(self.cursors, self.dots, ("flexion_deg", "contact_force")):
            cursor.set_xdata([t, t])
            dot.set_data([t], [c[column][row]])

    @property
    def animated(self) -> list[Any]:
        """The artists a frame changes, in drawing order."""
        artists = [self.tibia_fill, self.tibia_line, *self.ligament_lines, *self.ligament_names, self.femur_point,
                   self.tibia_point, self.arrow, self.clock, *self.cursors, *self.dots, *self.patella_artists]
        return sorted(artists, key=lambda a: a.get_zorder())

    def render(self, on_frame: Callable[[np.ndarray], None], progress: bool = False) -> None:
        """Draw every frame in turn and hand its RGBA pixels, (height, width, 4) uint8, to ``on_frame``.

        The figure is laid out and drawn once without the moving artists; each frame restores that
        background and draws only the moving artists over it (what a full redraw gives, at a fraction of
        the cost: axes, ticks and text are not drawn again).
        """
        canvas = FigureCanvasAgg(self.figure)
        self.update(0)
        moving = self.animated
        for artist in moving:
            artist.set_animated(True)
        canvas.draw()
        self.figure.set_layout_engine("none")  # the first layout holds for every frame
        background = canvas.copy_from_bbox(self.figure.bbox)
        meter = Progress(self.frames, "animate", unit="frame") if progress else None
        try:
            for k in range(self.frames):
                canvas.restore_region(background)
                self.update(k)
                for artist in moving:
                    self.figure.draw_artist(artist)
                on_frame(np.asarray(canvas.buffer_rgba()))
                if meter is not None:
                    meter.advance()
        finally:
            for artist in moving:
                artist.set_animated(False)
            if meter is not None:
                meter.close()


def _out(path: Path) -> str:
    """The animation's file as a message names it (the command line's ``--out``)."""
    return option("path", repr(str(path)), flag="--out")


def writer_for(path: Path) -> str:
    """``gif`` or ``mp4`` from the suffix of ``path``; OptionError for another, or for MP4 without ffmpeg."""
    kind = path.suffix.lower().lstrip(".")
    if kind not in ("gif", "mp4"):
        raise OptionError(f"{_out(path)}: unknown suffix; write a .gif (Pillow) or a .mp4 (ffmpeg)")
    if kind == "mp4" and shutil.which("ffmpeg") is None:
        raise OptionError(f"{_out(path)}: MP4 needs ffmpeg, which is not on PATH; write a .gif instead")
    return kind


def writer_note(path: Path) -> str:
    """The one line that says how ``path`` is written."""
    if writer_for(path) == "mp4":
        return f"writing {path}: MP4 through ffmpeg ({shutil.which('ffmpeg')})"
    found = "ffmpeg is on PATH too: name a .mp4 for MP4" if shutil.which("ffmpeg") else \
        "ffmpeg is not on PATH, which MP4 needs"
    return f"writing {path}: GIF through Pillow ({found})"


def frames_beyond_limit(duration: float, fps: float, speed: float, kind: str) -> str | None:
    """Why an animation (``kind`` ``gif`` or ``mp4``) of ``duration`` s at ``fps`` and ``speed`` has too many frames
    (:data:`MAX_GIF_FRAMES`, :data:`MAX_FRAMES`), or None."""
    frames = frame_count(duration, fps, speed)
    most = MAX_GIF_FRAMES if kind == "gif" else MAX_FRAMES
    if frames <= most:
        return None
    return (f"{frames} frames, more than the limit of {most} for "
            f"{'a GIF (held in memory until written)' if kind == 'gif' else 'an animation'}")


def default_output(folder: Path) -> Path:
    """``animation.mp4`` in ``folder`` when ffmpeg is on PATH, else ``animation.gif``."""
    return folder / DEFAULT_NAMES["mp4" if shutil.which("ffmpeg") else "gif"]


def _write_gif(animation: KneeAnimation, tmp: Path, progress: bool) -> None:
    from PIL import Image

    frames: list[Any] = []
    palette: list[Any] = []

    # Pillow >= 9.1 names its constants in enums; older versions have them on Image itself.
    mediancut = getattr(Image, "Quantize", Image).MEDIANCUT
    no_dither = getattr(Image, "Dither", Image).NONE

    def add(pixels: np.ndarray) -> None:
        image = Image.fromarray(pixels[:, :, :3])
        if not palette:  # one palette for all frames, from the first (which holds the colour bar's colours)
            palette.append(image.quantize(colors=255, method=mediancut))
        frames.append(image.quantize(palette=palette[0], dither=no_dither))

    animation.render(add, progress)
    duration = 10 * round(100.0 / animation.fps)  # ms, a whole number of the hundredths of a second GIF stores
    frames[0].save(tmp, format="GIF", save_all=True, append_images=frames[1:], duration=duration, loop=0)


def _write_mp4(animation: KneeAnimation, tmp: Path, progress: bool) -> None:
    width, height = (int(round(v * FRAME_DPI)) for v in FRAME_SIZE)
    command = [shutil.which("ffmpeg") or "ffmpeg", "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgba",
               "-s", f"{width}x{height}", "-r", f"{animation.fps:g}", "-i", "-", "-an", "-vcodec", "libx264",
               "-pix_fmt", "yuv420p", "-f", "mp4", str(tmp)]
    process = subprocess.Popen(command, stdin=subprocess.PIPE, stderr=subprocess.PIPE)
    assert process.stdin is not None
    stdin = process.stdin

    def send(pixels: np.ndarray) -> None:
        stdin.write(pixels.tobytes())

    try:
        animation.render(send, progress)
        stdin.close()
    except BrokenPipeError:
        pass
    finally:
        if not stdin.closed:
            stdin.close()
        error = process.stderr.read().decode(errors="replace").strip() if process.stderr else ""
        code = process.wait()
    if code != 0:
        raise AnimationError(f"ffmpeg failed (exit status {code}): {error.splitlines()[-1] if error else 'no message'}")


def write_animation(recording: Recording, path: str | Path | None = None, fps: float = DEFAULT_FPS,
                    speed: float = DEFAULT_SPEED, progress: bool = False) -> Path:
    """Render ``recording`` to a GIF (Pillow) or an MP4 (ffmpeg), atomically.

    Parameters
    ----------
    recording : Recording
    path : str or Path, optional
        ``.gif`` or ``.mp4``; default :func:`default_output` in the recording's folder.
    fps, speed : float
        As :func:`frame_count` (defaults 25 and 0.05).
    progress : bool, default False
        Show the progress meter on stderr.

    Returns
    -------
    Path
        The file written.
    """
    check_rates(fps, speed)
    target = Path(path) if path is not None else default_output(recording.source.parent)
    kind = writer_for(target)
    if not target.parent.is_dir():
        raise OptionError(f"{_out(target)}: folder {str(target.parent)!r} does not exist")
    too_many = frames_beyond_limit(float(recording.t[-1] - recording.t[0]), fps, speed, kind)
    if too_many is not None:
        raise OptionError(f"{option('fps', f'{fps:g}')} {option('speed', f'{speed:g}')}: {too_many}; lower "
                          f"{option('fps')} or raise {option('speed')}")
    if kind == "gif" and fps > MAX_GIF_FPS:
        raise OptionError(f"{option('fps', f'{fps:g}')}: a GIF shows at most {MAX_GIF_FPS:g} frames per second (its "
                          f"frame durations count hundredths of a second); lower {option('fps')}, or write .mp4")
    animation = KneeAnimation(recording, fps, speed)
    with replacing_path(target) as tmp:  # ffmpeg writes by name: into a private folder, created exclusively
        (_write_gif if kind == "gif" else _write_mp4)(animation, tmp, progress)
    return target


def animate(results: str | Path, path: str | Path | None = None, fps: float = DEFAULT_FPS,
            speed: float = DEFAULT_SPEED, progress: bool = False) -> Path:
    """Animate a run written by ``kneedae simulate --out`` (or :meth:`~kneedae.Solution.save`), as
    ``kneedae animate RESULTS_DIR`` does.

    Parameters
    ----------
    results : str or Path
        The run's folder (its ``summary.json`` and ``trajectory.csv``).
    path : str or Path, optional
        ``.gif`` or ``.mp4``; default ``animation.mp4`` in ``results`` when ffmpeg is on PATH, else
        ``animation.gif``.
    fps : float, default 25
        Frames per second of the video.
    speed : float, default 0.05
        Simulated seconds per second of video.
    progress : bool, default False
        Show the progress meter on stderr.

    Returns
    -------
    Path
        The file written.
    """
    return write_animation(load_recording(results), path, fps, speed, progress)
