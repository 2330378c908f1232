"""Animations of closed-loop runs: the formation converging, beside its bearing error.

A frame shows step ``k`` of a :class:`~trajopt.simulate.Trajectory`. On the left, in 3-D: the
agents (labelled ``1..n``), their body triads (the columns of ``R_i``), the measured edges, and for
each edge ``(i, j)`` two unit-length arrows at agent i,

* the measured bearing turned into the world frame, ``-R_i b_ij = (p_j - p_i) / |p_j - p_i|``
  (towards agent j; eq. (2) writes the bearing with ``p_i - p_j``, hence the sign), and
* the desired bearing as agent i would see it now, ``-R_i b*_ij``.

Rotations keep lengths, so the gap between the two arrow tips is ``|b*_ij - b_ij|`` and the bearing
error of eq. (7) is half the sum of the squared gaps (in arrow lengths). Behind the formation, as a
faded ghost, the desired formation mapped onto the current one by the best similarity transform
(:func:`~trajopt.plots.static.similarity_align`): bearings fix a formation only up to translation,
scale and a global rotation, so the ghost is the target the run is heading for. On the right:
``phi(k)`` over the whole run on a log axis, with a marker at step ``k``.

:func:`animation_scene` computes what the frames show (plain arrays, no matplotlib);
:func:`animate` draws them and writes ``.gif`` (Pillow, which ships with matplotlib), ``.html``
(a self-contained JavaScript player) or ``.mp4`` (ffmpeg: the ``video`` extra's imageio-ffmpeg, or
an ``ffmpeg`` on the PATH).
"""

from __future__ import annotations

import contextlib
import html
import math
import os
import re
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.animation import FuncAnimation
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from numpy.typing import NDArray

from trajopt.errors import InputError
from trajopt.formation import bearings
from trajopt.plots.static import (
    DESIRED_COLOR,
    FINAL_COLOR,
    TRIAD_COLORS,
    _auto_triad_scale,
    _cube_limits,
    _edge_array,
    _label_of,
    _positive,
    apply_similarity,
    similarity_align,
)

if TYPE_CHECKING:  # pragma: no cover
    from trajopt.scenario import Scenario
    from trajopt.simulate import Trajectory

Array = NDArray[np.float64]

#: Frames of an animation unless told otherwise (10 s at :data:`FPS`).
MAX_FRAMES = 120
#: Frames per second unless told otherwise.
FPS = 12
#: Share of the frames spread evenly in time; the rest follow the motion (:func:`frame_steps`).
TIME_SHARE = 0.25
#: File suffixes :func:`animate` writes.
SUFFIXES = (".gif", ".html", ".mp4")
#: Length of the bearing arrows, as a fraction of the median edge length.
ARROW_FRACTION = 0.4
#: Colour of the desired-bearing arrows (the measured ones take the formation's colour).
DESIRED_ARROW_COLOR = "tab:orange"

_MP4_HINT = "pip install 'trajopt[video]' (imageio-ffmpeg) or put ffmpeg on the PATH"


# ------------------------------------------------------------------------------------ computing
def frame_steps(
    traj: Trajectory,
    max_frames: int = MAX_FRAMES,
    time_share: float = TIME_SHARE,
    triad_scale: float | None = None,
) -> NDArray[np.int_]:
    """The steps an animation shows: every step if they fit, else ``max_frames`` chosen steps.

    With ``K`` steps and ``K + 1 <= max_frames`` states, every state is a frame. Otherwise exactly
    ``max_frames`` distinct steps, the first and the last among them, are placed evenly along a
    progress coordinate that mixes the picture's motion with time: a step's weight is
    ``(1 - time_share)`` times its share of the total motion plus ``time_share / K``, where a
    step's motion is the largest displacement of any agent or body-triad tip (triads of length
    ``triad_scale``, default a quarter of the median initial edge length). So a transient gets
    about one frame per step while the formation moves, and a long converged tail, where nothing
    visibly moves, only its ``time_share`` of evenly spaced frames.

    Examples
    --------
    >>> from trajopt.controllers import BearingGradient
    >>> from trajopt.scenario import paper_rigid
    >>> from trajopt.simulate import simulate
    >>> traj = simulate(paper_rigid(0), BearingGradient(), steps=400)
    >>> steps = frame_steps(traj, max_frames=40)
    >>> len(steps), int(steps[0]), int(steps[-1])
    (40, 0, 400)
    >>> bool(np.sum(steps < 100) > np.sum(steps >= 300))  # the early transient gets more
    True
    """
    max_frames = _check_int("max_frames", max_frames, 2)
    number = not isinstance(time_share, bool) and isinstance(time_share, int | float | np.number)
    if not (number and 0 < time_share <= 1):
        raise InputError(f"time_share must be a number in (0, 1], got {time_share!r}")
    K = int(traj.n_steps)
    if K + 1 <= max_frames:
        return np.arange(K + 1)
    p = np.asarray(traj.positions, dtype=float)
    R = np.asarray(traj.rotations, dtype=float)
    r = _auto_triad_scale(p[0], _edge_array(traj.edges)) if triad_scale is None else triad_scale
    # points drawn per agent: the agent and its three triad tips, p_i + r R_i e_c
    pts = np.concatenate([p[:, :, None, :], p[:, :, None, :] + r * np.swapaxes(R, -1, -2)], 2)
    motion = np.linalg.norm(np.diff(pts, axis=0), axis=-1).max(axis=(1, 2))  # (K,)
    total = float(motion.sum())
    weight = np.full(K, float(time_share) / K)
    if total > 0:
        weight += (1.0 - float(time_share)) * motion / total
    else:
        weight = np.full(K, 1.0 / K)
    u = np.concatenate([[0.0], np.cumsum(weight)])
    u /= u[-1]
    target = np.linspace(0.0, 1.0, max_frames)
    idx = np.clip(np.searchsorted(u, target), 1, K)
    idx -= (target - u[idx - 1]) <= (u[idx] - target)  # the step nearest each target
    for j in range(1, max_frames):  # distinct and increasing: at least one step apart ...
        idx[j] = max(idx[j], idx[j - 1] + 1)
    idx = np.minimum(idx, K - (max_frames - 1) + np.arange(max_frames))  # ... and ending at K
    return idx.astype(int)


@dataclass(frozen=True)
class AnimationScene:
    """What each frame of an animation shows, computed once (arrays indexed by frame).

    Attributes
    ----------
    steps : (F,) simulation step of each frame
    time : (F,) ``k eps`` (s)
    error : (F,) bearing error ``phi(k)`` (eq. (7))
    positions : (F, n, 3); rotations : (F, n, 3, 3) the formation
    edges : (m, 2) directed edges ``(i, j)``
    measured : (F, m, 3) ``-R_i b_ij``, unit world direction from agent i to agent j
    desired : (F, m, 3) ``-R_i b*_ij``, the desired bearing in the world frame
    ghost_positions, ghost_rotations : (F, n, 3), (F, n, 3, 3) the desired formation aligned by
        similarity to each frame's formation, or None without a desired configuration
    ghost_scale : (F,) scale of that similarity, or None
    triad_scale, arrow_length : lengths of the triad segments and the bearing arrows
    limits : (3, 2) fixed axis limits (a cube holding everything drawn in any frame)
    error_all, time_all : (K+1,) the whole run's bearing error and times (the error panel)
    label : run label (``meta["label"]`` or the controller); scenario : scenario name
    """

    steps: NDArray[np.int_]
    time: Array
    error: Array
    positions: Array
    rotations: Array
    edges: NDArray[np.int_]
    measured: Array
    desired: Array
    ghost_positions: Array | None
    ghost_rotations: Array | None
    ghost_scale: Array | None
    triad_scale: float
    arrow_length: float
    limits: Array
    error_all: Array
    time_all: Array
    label: str
    scenario: str

    @property
    def n_frames(self) -> int:
        return int(len(self.steps))


def _desired_configuration(
    traj: Trajectory, scenario: Scenario | None
) -> tuple[Array, Array] | None:
    """The scenario's desired configuration, else one that realises its bearings, else None."""
    if scenario is None:
        return None
    if scenario.n != traj.positions.shape[1] or not np.array_equal(scenario.edges, traj.edges):
        raise InputError(
            f"animate: scenario {scenario.name!r} ({scenario.n} agents, {scenario.m} edges) is "
            f"not the one of the trajectory ({traj.positions.shape[1]} agents, "
            f"{len(traj.edges)} edges on {traj.scenario!r})"
        )
    target = scenario.target_configuration()
    if target is not None:
        return np.asarray(target[0], float), np.asarray(target[1], float)
    real = scenario.realisation()
    if real is not None and real.realised:
        return real.positions, real.rotations
    return None


def animation_scene(
    traj: Trajectory,
    scenario: Scenario | None = None,
    max_frames: int = MAX_FRAMES,
    ghost: bool = True,
) -> AnimationScene:
    """Compute every frame of :func:`animate`: formation, bearing arrows, ghost, fixed limits.

    Parameters
    ----------
    traj : the run
    scenario : the run's scenario, for the ghost: its desired configuration, or when it has none
        a configuration realising its bearings (:meth:`~trajopt.scenario.Scenario.realisation`).
        Without it (or with ``ghost=False``) there is no ghost.
    max_frames : at most this many frames (:func:`frame_steps`)
    ghost : compute the similarity-aligned desired formation

    Examples
    --------
    >>> from trajopt.controllers import BearingGradient
    >>> from trajopt.scenario import paper_rigid
    >>> from trajopt.simulate import simulate
    >>> sc = paper_rigid(0)
    >>> scene = animation_scene(simulate(sc, BearingGradient(), steps=10), sc, max_frames=5)
    >>> scene.steps.tolist(), scene.ghost_positions.shape
    ([0, 2, 5, 7, 10], (5, 7, 3))
    >>> bool(np.allclose(0.5 * ((scene.measured - scene.desired) ** 2).sum((1, 2)), scene.error))
    True
    """
    target = _desired_configuration(traj, scenario) if ghost else None
    edges = _edge_array(traj.edges)
    positions = np.asarray(traj.positions, dtype=float)
    rotations = np.asarray(traj.rotations, dtype=float)
    ref = positions[0] if target is None else target[0]
    triad_scale = _auto_triad_scale(ref, edges)
    steps = frame_steps(traj, max_frames, triad_scale=triad_scale)
    p, R = positions[steps], rotations[steps]
    if len(edges):
        Ri = R[:, edges[:, 0]]  # (F, m, 3, 3): attitude of the measuring agent
        measured = -np.einsum("fmab,fmb->fma", Ri, bearings(p, R, edges))
        desired = -np.einsum("fmab,mb->fma", Ri, np.asarray(traj.desired_bearings, float))
        length = np.linalg.norm(ref[edges[:, 0]] - ref[edges[:, 1]], axis=1)
        arrow_length = ARROW_FRACTION * float(np.median(length))
    else:
        measured = desired = np.zeros((len(steps), 0, 3))
        arrow_length = 0.0
    gp = gR = gs = None
    if target is not None:
        gp, gR, gs = np.empty_like(p), np.empty_like(R), np.empty(len(steps))
        for f in range(len(steps)):
            s, Q, t = similarity_align(target[0], p[f])
            gp[f], gR[f] = apply_similarity(target[0], target[1], s, Q, t)
            gs[f] = s
    drawn = [p, p[:, :, None, :] + triad_scale * np.swapaxes(R, -1, -2)]
    if len(edges):
        drawn.append(p[:, edges[:, 0]][:, :, None, :] + arrow_length * measured[:, :, None, :])
        drawn.append(p[:, edges[:, 0]][:, :, None, :] + arrow_length * desired[:, :, None, :])
    if gp is not None:
        drawn += [gp, gp[:, :, None, :] + triad_scale * np.swapaxes(gR, -1, -2)]
    limits = _cube_limits(np.vstack([d.reshape(-1, 3) for d in drawn]))
    err = np.asarray(traj.bearing_error, dtype=float)
    time_all = traj.step * np.arange(len(err))
    return AnimationScene(
        steps=steps,
        time=time_all[steps],
        error=err[steps],
        positions=p,
        rotations=R,
        edges=edges,
        measured=measured,
        desired=desired,
        ghost_positions=gp,
        ghost_rotations=gR,
        ghost_scale=gs,
        triad_scale=triad_scale,
        arrow_length=arrow_length,
        limits=limits,
        error_all=err,
        time_all=time_all,
        label=_label_of(traj),
        scenario=str(traj.scenario),
    )


def _arrow_segments(starts: Array, directions: Array, length: float) -> Array:
    """Shaft and two barbs of each arrow ``start -> start + length * direction``: (3m, 2, 3)."""
    if not len(starts):
        return np.zeros((0, 2, 3))
    u = directions
    tips = starts + length * u
    # a unit vector normal to u: u x (the axis u is least aligned with)
    axis = np.eye(3)[np.argmin(np.abs(u), axis=1)]
    w = np.cross(u, axis)
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    head = 0.25 * length
    barb1 = tips - head * (0.9 * u + 0.4 * w)
    barb2 = tips - head * (0.9 * u - 0.4 * w)
    segs = np.stack([np.stack([starts, tips], 1), np.stack([tips, barb1], 1)], 0)
    return np.concatenate([segs, np.stack([tips, barb2], 1)[None]], 0).reshape(-1, 2, 3)


def _triad_segments(p: Array, R: Array, scale: float) -> Array:
    """Segments ``p_i -> p_i + scale R_i e_c`` for agents i and axes c, shape (3n, 2, 3)."""
    tips = p[:, None, :] + scale * np.swapaxes(R, -1, -2)
    return np.stack([np.repeat(p, 3, axis=0), tips.reshape(-1, 3)], axis=1)


def _edge_segments(p: Array, edges: NDArray[np.int_]) -> Array:
    return np.stack([p[edges[:, 0]], p[edges[:, 1]]], axis=1).reshape(-1, 2, 3)


# ------------------------------------------------------------------------------------- drawing
class _FrameCanvas(FigureCanvasAgg):
    """An Agg canvas that renders when a frame is written, not on ``draw_idle``.

    The writers render every frame through ``savefig``; matplotlib's animation also asks for an
    idle redraw after each frame, a second full render with no screen to show it. Keeping one
    canvas (not a new one per ``savefig``) also keeps its renderer, whose text layouts and
    mathtext are cached from frame to frame.
    """

    def draw_idle(self, *args, **kwargs) -> None:
        pass


class FormationAnimation(FuncAnimation):
    """A :class:`~matplotlib.animation.FuncAnimation` of an :class:`AnimationScene`.

    ``scene`` holds what every frame shows, ``fig`` the figure drawn on (``ax3d`` and
    ``ax_error`` its two panels, ``heading`` the title that gives the step and the error),
    ``fps`` the frame rate; :meth:`draw` draws one frame (the writers call it for each frame in
    turn, and the figure shows the frame drawn last).
    """

    def __init__(
        self,
        scene: AnimationScene,
        fps: float = FPS,
        figsize: tuple[float, float] = (10.0, 4.6),
        dpi: float = 100.0,
        desired_arrows: bool = True,
        title: str | None = None,
    ) -> None:
        from mpl_toolkits.mplot3d.art3d import Line3DCollection

        self.scene = scene
        self.title = title
        self.fps = _check_fps(fps)
        fig = Figure(figsize=figsize, dpi=dpi)
        _FrameCanvas(fig)
        self.fig = fig
        gs = fig.add_gridspec(
            1, 2, width_ratios=(1.4, 1.0), left=0.0, right=0.97, bottom=0.12, top=0.88, wspace=0.18
        )
        ax = fig.add_subplot(gs[0, 0], projection="3d")
        self.ax3d = ax
        lim = scene.limits
        ax.set_xlim(*lim[0])
        ax.set_ylim(*lim[1])
        ax.set_zlim(*lim[2])
        ax.set_box_aspect((1, 1, 1), zoom=1.2)
        ax.set_autoscale_on(False)
        ax.set_xlabel("x", labelpad=-8)
        ax.set_ylabel("y", labelpad=-8)
        ax.set_zlabel("z", labelpad=-8)
        ax.tick_params(labelsize=6, pad=0)
        n = scene.positions.shape[1]
        ghost = scene.ghost_positions is not None
        if ghost:
            self._ghost_edges = Line3DCollection(
                [], colors=DESIRED_COLOR, linewidths=0.8, linestyles="--", alpha=0.45
            )
            ax.add_collection3d(self._ghost_edges, autolim=False)
            self._ghost_triads = Line3DCollection(
                [], colors=[c for _ in range(n) for c in TRIAD_COLORS], linewidths=1.0, alpha=0.3
            )
            ax.add_collection3d(self._ghost_triads, autolim=False)
            (self._ghost_agents,) = ax.plot(
                [], [], [], "o", color=DESIRED_COLOR, mfc="none", ms=6, alpha=0.6, ls=""
            )
        self._edges = Line3DCollection([], colors="0.55", linewidths=0.7)
        ax.add_collection3d(self._edges, autolim=False)
        self._triads = Line3DCollection(
            [], colors=[c for _ in range(n) for c in TRIAD_COLORS], linewidths=1.5
        )
        ax.add_collection3d(self._triads, autolim=False)
        self._measured = Line3DCollection([], colors=FINAL_COLOR, linewidths=2.0)
        ax.add_collection3d(self._measured, autolim=False)
        self._desired = None
        if desired_arrows:
            self._desired = Line3DCollection([], colors=DESIRED_ARROW_COLOR, linewidths=1.0)
            ax.add_collection3d(self._desired, autolim=False)
        (self._agents,) = ax.plot([], [], [], "o", color=FINAL_COLOR, ms=4.5, ls="")
        self._labels = [
            ax.text(0, 0, 0, f" {i + 1}", fontsize=7, color=FINAL_COLOR) for i in range(n)
        ]
        handles = [
            Line2D([], [], color=FINAL_COLOR, marker="o", ms=4, label="formation, measured bearing")
        ]
        if desired_arrows:
            handles.append(
                Line2D([], [], color=DESIRED_ARROW_COLOR, lw=1.2, label="desired bearing")
            )
        if ghost:
            ghost_handle = Line2D([], [], color=DESIRED_COLOR, marker="o", mfc="none", ls="--")
            ghost_handle.set_label("desired formation, aligned")
            handles.append(ghost_handle)
        ax.legend(handles=handles, loc="upper left", fontsize=6, bbox_to_anchor=(0.0, 1.08))

        ax2 = fig.add_subplot(gs[0, 1])
        self.ax_error = ax2
        ax2.semilogy(scene.time_all, _positive(scene.error_all), color="k", lw=1.2)
        ax2.set_xlabel("time t = k eps (s)", fontsize=8)
        ax2.set_ylabel("bearing error phi (eq. 7)", fontsize=8)
        ax2.tick_params(labelsize=7)
        ax2.grid(True, which="major", alpha=0.3)
        ax2.set_title(f"{scene.label} on {scene.scenario}", fontsize=9)
        self._cursor = ax2.axvline(scene.time[0], color=FINAL_COLOR, lw=0.8, alpha=0.6)
        (self._marker,) = ax2.plot([], [], "o", color=FINAL_COLOR, ms=6)
        self.heading = fig.suptitle("", fontsize=10)
        super().__init__(
            fig,
            self.draw,
            frames=range(scene.n_frames),
            init_func=list,  # nothing to reset: a render never replaces the frame drawn last
            interval=1000.0 / fps,
            repeat=True,
            cache_frame_data=False,
        )
        # matplotlib warns when an animation is deleted unrendered, for GUI animations lost to
        # garbage collection; this one is drawn on demand (a writer, to_jshtml, or draw())
        self._draw_was_started = True
        self.draw(0)

    def draw(self, frame: int) -> list:
        """Draw frame ``frame`` (0-based) and return the artists it changed."""
        s = self.scene
        if not 0 <= frame < s.n_frames:
            raise InputError(f"frame {frame} out of range 0..{s.n_frames - 1}")
        p, R, e = s.positions[frame], s.rotations[frame], s.edges
        changed: list = [self._agents, self._edges, self._triads, self._measured]
        self._agents.set_data_3d(p[:, 0], p[:, 1], p[:, 2])
        for label, xyz in zip(self._labels, p, strict=True):
            label.set_position_3d(xyz)
        self._edges.set_segments(_edge_segments(p, e))
        self._triads.set_segments(_triad_segments(p, R, s.triad_scale))
        start = p[e[:, 0]]
        self._measured.set_segments(_arrow_segments(start, s.measured[frame], s.arrow_length))
        if self._desired is not None:
            self._desired.set_segments(_arrow_segments(start, s.desired[frame], s.arrow_length))
            changed.append(self._desired)
        if s.ghost_positions is not None:
            gp, gR = s.ghost_positions[frame], s.ghost_rotations[frame]
            self._ghost_agents.set_data_3d(gp[:, 0], gp[:, 1], gp[:, 2])
            self._ghost_edges.set_segments(_edge_segments(gp, e))
            self._ghost_triads.set_segments(_triad_segments(gp, gR, s.triad_scale))
            changed += [self._ghost_agents, self._ghost_edges, self._ghost_triads]
        t, err = s.time[frame], s.error[frame]
        self._cursor.set_xdata([t, t])
        self._marker.set_data([t], [err if err > 0 else np.nan])
        k, K = int(s.steps[frame]), int(s.steps[-1])
        head = f"{self.title}: " if self.title else ""
        self.heading.set_text(f"{head}step {k} of {K} (t = {t:.3g} s), phi = {err:.2e}")
        return changed + [self._cursor, self._marker, self.heading]


# --------------------------------------------------------------------------------------- files
def _check_int(what: str, value: object, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < low:
        raise InputError(f"{what} must be an integer >= {low}, got {value!r}")
    return int(value)


def _check_fps(fps: object) -> float:
    ok = not isinstance(fps, bool) and isinstance(fps, int | float | np.number)
    if not (ok and math.isfinite(fps) and fps > 0):
        raise InputError(f"fps must be a positive finite number, got {fps!r}")
    return float(fps)


def ffmpeg_executable() -> str | None:
    """The ffmpeg used for ``.mp4``: imageio-ffmpeg's bundled binary, else one on the PATH."""
    try:
        import imageio_ffmpeg
    except ImportError:
        imageio_ffmpeg = None
    if imageio_ffmpeg is not None:
        with contextlib.suppress(RuntimeError):  # no binary for this platform
            return str(imageio_ffmpeg.get_ffmpeg_exe())
    return shutil.which("ffmpeg")


def animation_path(path: str | Path) -> Path:
    """Check an animation file name before any work: a known suffix (:data:`SUFFIXES`), ffmpeg
    for ``.mp4``; then create its folder. Raises :class:`~trajopt.errors.InputError` naming the
    suffix or the folder at fault.

    Examples
    --------
    >>> try:
    ...     animation_path("run.avi")
    ... except InputError as exc:
    ...     print(exc)
    animation file run.avi: unknown suffix '.avi' (choose .gif, .html, .mp4)
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        what = f"unknown suffix {path.suffix!r}" if path.suffix else "no suffix"
        raise InputError(f"animation file {path}: {what} (choose {', '.join(SUFFIXES)})")
    if suffix == ".mp4" and ffmpeg_executable() is None:
        raise InputError(f"animation file {path}: writing .mp4 needs ffmpeg ({_MP4_HINT})")
    if path.is_dir():
        raise InputError(f"animation file {path} is a directory")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise InputError(f"animation file {path}: {path.parent} is not a directory") from None
    return path


#: Text for the player's button icons, which matplotlib loads from a web font.
_BUTTON_TEXT = {
    "fa-minus": "&minus;",
    "fa-fast-backward": "&#x23EE;",
    "fa-step-backward": "&#x25C1;",
    "fa-play fa-flip-horizontal": "&#x25C0;",
    "fa-pause": "&#x23F8;",
    "fa-play": "&#x25B6;",
    "fa-step-forward": "&#x25B7;",
    "fa-fast-forward": "&#x23ED;",
    "fa-plus": "+",
}


def _html_page(player: str, title: str) -> str:
    """matplotlib's JavaScript player as a page that needs nothing from the network: the web-font
    stylesheet it links is dropped and its button icons become text."""
    player = re.sub(r"<link[^>]*font-awesome[^>]*>", "", player)
    player = re.sub(
        r'<i class="fa (fa-[a-z-]+(?: fa-flip-horizontal)?)"></i>',
        lambda m: _BUTTON_TEXT.get(m.group(1), m.group(0)),
        player,
    )
    return (
        f'<!DOCTYPE html>\n<html>\n<head>\n<meta charset="utf-8">\n<title>{html.escape(title)}'
        f"</title>\n</head>\n<body>\n{player}\n</body>\n</html>\n"
    )


def save_animation(anim: FormationAnimation, path: str | Path, fps: float | None = None) -> Path:
    """Write ``anim`` to ``path`` by its suffix (:data:`SUFFIXES`), at ``fps`` frames per second
    (default the animation's own), atomically: a temp file beside it, renamed when complete."""
    path = animation_path(path)
    fps = anim.fps if fps is None else _check_fps(fps)
    suffix = path.suffix.lower()
    fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=suffix)
    os.close(fd)
    tmp = Path(name)
    try:
        if suffix == ".gif":
            from matplotlib.animation import PillowWriter

            anim.save(tmp, writer=PillowWriter(fps=fps))
        elif suffix == ".html":
            import matplotlib

            pixels = anim.scene.n_frames * np.prod(anim.fig.get_size_inches()) * anim.fig.dpi**2
            limit = max(20.0, 4 * pixels / 2**20)  # MB; a PNG frame takes well under 4 B a pixel
            with matplotlib.rc_context({"animation.embed_limit": limit}):
                player = anim.to_jshtml(fps=fps, default_mode="loop")
            tmp.write_text(_html_page(player, path.stem), encoding="utf-8")
        else:
            import matplotlib
            from matplotlib.animation import FFMpegWriter

            with matplotlib.rc_context({"animation.ffmpeg_path": ffmpeg_executable()}):
                anim.save(tmp, writer=FFMpegWriter(fps=fps))
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def animate(
    traj: Trajectory,
    scenario: Scenario | None = None,
    *,
    path: str | Path | None = None,
    fps: float = FPS,
    max_frames: int = MAX_FRAMES,
    desired_arrows: bool = True,
    ghost: bool = True,
    figsize: tuple[float, float] = (10.0, 4.6),
    dpi: float = 100.0,
    title: str | None = None,
) -> FormationAnimation | Path:
    """Animate a run: the formation in 3-D beside its bearing error (module docstring).

    Parameters
    ----------
    traj : the run (:func:`trajopt.simulate.simulate`)
    scenario : its scenario, for the ghost (the desired formation aligned by similarity)
    path : write the animation here instead of returning it: ``.gif``, ``.html`` (a
        self-contained player) or ``.mp4`` (needs ffmpeg: ``pip install 'trajopt[video]'``)
    fps : frames per second
    max_frames : at most this many frames, chosen by :func:`frame_steps`
    desired_arrows : draw the desired bearings beside the measured ones
    ghost : draw the aligned desired formation (needs ``scenario``)
    figsize, dpi : figure size (inches) and resolution; frames are ``figsize * dpi`` pixels
    title : prefix of every frame's title (which gives the step and the bearing error)

    Returns
    -------
    The :class:`FormationAnimation` (a ``FuncAnimation``; in a notebook show it with
    ``IPython.display.HTML(anim.to_jshtml())``), or the path written when ``path`` is given.

    Examples
    --------
    >>> from trajopt.controllers import BearingGradient
    >>> from trajopt.scenario import paper_rigid
    >>> from trajopt.simulate import simulate
    >>> sc = paper_rigid(0)
    >>> traj = simulate(sc, BearingGradient(), steps=5)
    >>> anim = animate(traj, sc, figsize=(5, 2.5), dpi=40)
    >>> anim.scene.n_frames
    6
    >>> artists = anim.draw(5)
    >>> anim.heading.get_text()
    'step 5 of 5 (t = 0.5 s), phi = 9.21e+00'
    """
    fps = _check_fps(fps)
    if path is not None:
        path = animation_path(path)  # a bad name fails before any drawing
    scene = animation_scene(traj, scenario, max_frames=max_frames, ghost=ghost)
    anim = FormationAnimation(
        scene, fps=fps, figsize=figsize, dpi=dpi, desired_arrows=desired_arrows, title=title
    )
    if path is None:
        return anim
    return save_animation(anim, path)


__all__ = [
    "FPS",
    "MAX_FRAMES",
    "SUFFIXES",
    "TIME_SHARE",
    "AnimationScene",
    "FormationAnimation",
    "animate",
    "animation_path",
    "animation_scene",
    "ffmpeg_executable",
    "frame_steps",
    "save_animation",
]
