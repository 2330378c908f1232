"""Still figures of formations and closed-loop runs (paper Section V, Figs. 1-4).

Every function builds on :class:`matplotlib.figure.Figure` directly (no pyplot state, safe under
the Agg backend and in worker processes), returns the Figure it drew on and never calls
``plt.show``. Functions that make a figure accept ``fig=`` to draw into an existing
:class:`~matplotlib.figure.Figure` or :class:`~matplotlib.figure.SubFigure` instead (the PDF reports
use this to place vector figures on a page).

Agents are labelled ``1..n`` as in the paper (the API counts from 0). Directed edge ``(i, j)``
(agent i measures agent j) is drawn as an arrow from agent i to agent j; body triads show the
columns of ``R_i`` (body x, y, z axes in the world frame) as short red, green and blue segments.

Bearing-only targets fix a formation only up to translation, scale and (with body-frame bearings)
a global rotation: ``p -> s Q p + t``, ``R_i -> Q R_i`` leaves every ``b_ij`` unchanged. So the
formation figure also shows the final formation mapped onto the desired one by the best similarity
transform (Umeyama, IEEE TPAMI 13(4), 1991), :func:`similarity_align`.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.figure import Figure, SubFigure
from numpy.typing import ArrayLike, NDArray

from trajopt.errors import InputError

if TYPE_CHECKING:  # pragma: no cover
    from mpl_toolkits.mplot3d import Axes3D

    from trajopt.scenario import Scenario
    from trajopt.simulate import Trajectory

Array = NDArray[np.float64]
FigureLike = Figure | SubFigure

#: Colours of the desired and the final formation (paper Fig. 2: desired red, final blue).
DESIRED_COLOR = "tab:red"
FINAL_COLOR = "tab:blue"
#: Colours of the body x, y, z axes.
TRIAD_COLORS = ("#d62728", "#2ca02c", "#1f77b4")
#: Quantities :func:`figure_timeseries` can draw.
QUANTITIES = ("error", "omega", "speed", "cost")


# ---------------------------------------------------------------------------------------- helpers
def similarity_align(source: ArrayLike, target: ArrayLike) -> tuple[float, Array, Array]:
    """Best similarity ``target ~ s Q source + t`` in least squares (Umeyama 1991, eqs. (40)-(42)).

    Parameters
    ----------
    source, target : array_like, shape (n, 3)

    Returns
    -------
    s : float, scale (> 0 unless ``source`` is a single point)
    Q : (3, 3) rotation (det +1)
    t : (3,) translation
    """
    X = np.asarray(source, dtype=float)
    Y = np.asarray(target, dtype=float)
    if X.shape != Y.shape or X.ndim != 2 or X.shape[1] != 3:
        raise InputError(f"similarity_align needs two (n, 3) arrays, got {X.shape}, {Y.shape}")
    mx, my = X.mean(axis=0), Y.mean(axis=0)
    Xc, Yc = X - mx, Y - my
    var_x = float(np.sum(Xc * Xc)) / len(X)
    cov = Yc.T @ Xc / len(X)
    U, S, Vt = np.linalg.svd(cov)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0])
    Q = U @ D @ Vt
    s = float(np.trace(np.diag(S) @ D) / var_x) if var_x > 0 else 1.0
    t = my - s * Q @ mx
    return s, Q, t


def apply_similarity(
    positions: ArrayLike, rotations: ArrayLike | None, s: float, Q: Array, t: Array
) -> tuple[Array, Array | None]:
    """``p -> s Q p + t`` and ``R_i -> Q R_i``; body-frame bearings are invariant under it."""
    p = s * np.asarray(positions, dtype=float) @ Q.T + t
    R = None if rotations is None else np.einsum("ab,nbc->nac", Q, np.asarray(rotations, float))
    return p, R


def shape_residual(final: ArrayLike, desired: ArrayLike) -> float:
    """RMS distance after similarity alignment, relative to the desired formation's RMS radius.

    Zero iff ``final`` is a translated, scaled and rotated copy of ``desired``.
    """
    s, Q, t = similarity_align(final, desired)
    aligned, _ = apply_similarity(final, None, s, Q, t)
    d = np.asarray(desired, dtype=float)
    radius = float(np.sqrt(np.mean(np.sum((d - d.mean(0)) ** 2, axis=1))))
    rms = float(np.sqrt(np.mean(np.sum((aligned - d) ** 2, axis=1))))
    return rms / radius if radius > 0 else rms


def _new_figure(fig: FigureLike | None, size: tuple[float, float]) -> FigureLike:
    return Figure(figsize=size) if fig is None else fig


def _size_inches(fig: FigureLike) -> tuple[float, float]:
    """Width and height of a figure or subfigure in inches."""
    dpi = fig.get_figure(root=True).dpi if isinstance(fig, SubFigure) else fig.dpi
    return fig.bbox.width / dpi, fig.bbox.height / dpi


def _cell(gs, grid: tuple[int, int], k: int):
    return gs[k, 0] if grid[1] == 1 else gs[0, k]


def _edge_array(edges: ArrayLike) -> NDArray[np.int_]:
    return np.asarray(edges, dtype=int).reshape(-1, 2)


def _set_equal_3d(ax: Axes3D, points: Array) -> None:
    """Cube limits around every point drawn so far on ``ax`` (equal scale on the three axes)."""
    prev = getattr(ax, "_trajopt_points", None)
    pts = points if prev is None else np.vstack([prev, points])
    ax._trajopt_points = pts  # type: ignore[attr-defined]
    lim = _cube_limits(pts)
    ax.set_xlim(*lim[0])
    ax.set_ylim(*lim[1])
    ax.set_zlim(*lim[2])
    ax.set_box_aspect((1, 1, 1))


def _cube_limits(points: Array) -> Array:
    """Limits ``(3, 2)`` of a cube holding ``points`` with a 10% margin (equal scale on x, y, z)."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    c = 0.5 * (lo + hi)
    r = 0.55 * float(np.max(hi - lo)) or 1.0
    return np.stack([c - r, c + r], axis=1)


def _auto_triad_scale(positions: Array, edges: NDArray[np.int_]) -> float:
    if len(edges):
        d = np.linalg.norm(positions[edges[:, 0]] - positions[edges[:, 1]], axis=1)
        if np.any(d > 0):
            return 0.25 * float(np.median(d[d > 0]))
    span = float(np.ptp(positions, axis=0).max()) if len(positions) > 1 else 1.0
    return 0.1 * span if span > 0 else 0.1


def _label_of(tr: Trajectory) -> str:
    meta = tr.meta if isinstance(tr.meta, dict) else {}
    return str(meta.get("label", tr.controller))


def _positive(x: ArrayLike) -> Array:
    """Non-positive values as NaN, so a log axis shows a gap instead of a warning."""
    x = np.asarray(x, dtype=float)
    return np.where(x > 0, x, np.nan)


# ------------------------------------------------------------------------------------- formations
def plot_formation(
    ax3d: Axes3D,
    positions: ArrayLike,
    rotations: ArrayLike | None,
    edges: ArrayLike,
    color: str = FINAL_COLOR,
    label: str | None = None,
    triad_scale: float | None = None,
    agent_labels: bool = True,
) -> FigureLike:
    """Draw one formation on a 3D axes: agents (labelled 1..n), measured edges, body triads.

    Parameters
    ----------
    ax3d : mpl_toolkits.mplot3d.Axes3D
    positions : (n, 3)
    rotations : (n, 3, 3) or None (no triads)
    edges : (m, 2) directed edges ``(i, j)``, drawn as arrows from agent i to agent j
    color : colour of agents and edges
    label : legend label of the agents
    triad_scale : length of the triad segments (default a quarter of the median edge length)
    agent_labels : write ``1..n`` next to the agents

    Returns
    -------
    The figure (or subfigure) holding ``ax3d``.
    """
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    p = np.asarray(positions, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError(f"positions: expected shape (n, 3), got {p.shape}")
    e = _edge_array(edges)
    if len(e) and (e.min() < 0 or e.max() >= len(p)):
        raise InputError(f"edges: agent index out of range 0..{len(p) - 1}")
    ax3d.scatter(p[:, 0], p[:, 1], p[:, 2], color=color, s=28, label=label, depthshade=False)
    if agent_labels:
        for k, (x, y, z) in enumerate(p):
            ax3d.text(x, y, z, f"  {k + 1}", color=color, fontsize=8)
    if len(e):
        start, d = p[e[:, 0]], p[e[:, 1]] - p[e[:, 0]]
        ax3d.quiver(
            start[:, 0],
            start[:, 1],
            start[:, 2],
            d[:, 0],
            d[:, 1],
            d[:, 2],
            color=color,
            arrow_length_ratio=0.12,
            linewidth=1.0,
            alpha=0.8,
        )
    points = [p]
    if rotations is not None:
        R = np.asarray(rotations, dtype=float)
        if R.shape != (len(p), 3, 3):
            raise InputError(f"rotations: expected shape ({len(p)}, 3, 3), got {R.shape}")
        scale = _auto_triad_scale(p, e) if triad_scale is None else float(triad_scale)
        tips = p[:, None, :] + scale * np.swapaxes(R, 1, 2)  # tips[i, c] = p_i + scale R_i[:, c]
        segs = [(p[i], tips[i, c]) for i in range(len(p)) for c in range(3)]
        colors = [TRIAD_COLORS[c] for _ in range(len(p)) for c in range(3)]
        ax3d.add_collection3d(Line3DCollection(segs, colors=colors, linewidths=1.4))
        points.append(tips.reshape(-1, 3))
    _set_equal_3d(ax3d, np.vstack(points))
    ax3d.set_xlabel("x")
    ax3d.set_ylabel("y")
    ax3d.set_zlabel("z")
    return ax3d.figure


def figure_formation(
    desired: tuple[ArrayLike, ArrayLike | None] | None,
    final: tuple[ArrayLike, ArrayLike | None] | None,
    edges: ArrayLike,
    title: str | None = None,
    fig: FigureLike | None = None,
    vertical: bool = False,
    note: bool = True,
    final_label: str = "final",
    final_title: str = "desired and final, as simulated",
) -> FigureLike:
    """Desired formation (red) and final formation (blue), in the style of paper Figs. 1-2.

    With both given, the left (or top) panel shows the two as they are, and the right (or bottom)
    panel the final formation mapped onto the desired one by the best similarity transform
    (:func:`similarity_align`: translation, scale and global rotation, all of which leave the
    body-frame bearings unchanged), with the remaining relative shape residual in its title.

    Parameters
    ----------
    desired : ``(positions, rotations)`` or None (unknown: only the final formation is drawn)
    final : ``(positions, rotations)`` or None (only the desired formation is drawn, paper Fig. 1)
    edges : (m, 2) directed edges
    title : figure title
    fig : draw into this figure or subfigure instead of a new one
    vertical : stack the two panels vertically
    note : write a one-line explanation of the aligned panel at the bottom
    final_label, final_title : legend label of the second formation and the first panel's title
        (for a formation that was not simulated, e.g. a hand-made counterexample)

    Returns
    -------
    Figure (or the given subfigure) with one 3D axes per panel.
    """
    if desired is None and final is None:
        raise InputError("figure_formation needs a desired or a final formation")
    panels = 2 if (desired is not None and final is not None) else 1
    size = (6.0, 5.0) if panels == 1 else ((6.0, 10.0) if vertical else (12.0, 5.5))
    fig = _new_figure(fig, size)
    grid = ((2, 1) if vertical else (1, 2)) if panels == 2 else (1, 1)
    _, height = _size_inches(fig)
    gs = fig.add_gridspec(
        *grid,
        left=0.02,
        right=0.95,
        bottom=(0.55 if (note and panels == 2) else 0.3) / height,
        top=1.0 - (0.75 if title else 0.45) / height,
        wspace=0.12,
        hspace=0.15,
    )
    axes = [fig.add_subplot(_cell(gs, grid, k), projection="3d") for k in range(panels)]
    if final is None:
        assert desired is not None
        plot_formation(axes[0], desired[0], desired[1], edges, DESIRED_COLOR, "desired")
        axes[0].set_title("desired formation", fontsize=10)
    elif desired is None:
        plot_formation(axes[0], final[0], final[1], edges, FINAL_COLOR, "final")
        axes[0].set_title("final formation (no desired configuration known)", fontsize=10)
    else:
        pd = np.asarray(desired[0], dtype=float)
        pf = np.asarray(final[0], dtype=float)
        scale = _auto_triad_scale(pd, _edge_array(edges))
        ax = axes[0]
        plot_formation(ax, pd, desired[1], edges, DESIRED_COLOR, "desired", scale)
        plot_formation(ax, pf, final[1], edges, FINAL_COLOR, final_label, scale)
        ax.set_title(final_title, fontsize=10)
        s, Q, t = similarity_align(pf, pd)
        pa, Ra = apply_similarity(pf, final[1], s, Q, t)
        ax = axes[1]
        plot_formation(ax, pd, desired[1], edges, DESIRED_COLOR, "desired", scale)
        plot_formation(ax, pa, Ra, edges, FINAL_COLOR, f"{final_label}, aligned", scale)
        ax.set_title(
            f"final aligned by similarity (scale {s:.3g})\n"
            f"shape residual {shape_residual(pf, pd):.2g}",
            fontsize=10,
        )
        if note:
            fig.text(
                0.5,
                0.01,
                "Right: the final formation mapped by the best similarity transform (translation, "
                "scale, rotation; Umeyama 1991), which leaves body-frame bearings unchanged.\n"
                "Shape residual: RMS distance after alignment / RMS radius of the desired "
                "formation (0 = same shape).",
                ha="center",
                va="bottom",
                fontsize=7,
            )
    for ax in axes:
        ax.legend(loc="upper left", fontsize=7)
    if title:
        fig.suptitle(title, fontsize=11)
    return fig


# ------------------------------------------------------------------------------------ time series
def figure_timeseries(
    trajectories: Sequence[Trajectory],
    quantity: str,
    fig: FigureLike | None = None,
    title: str | None = None,
) -> FigureLike:
    """Time series of closed-loop runs; time axis in seconds, ``t = k eps``.

    Parameters
    ----------
    trajectories : runs to draw (labelled by ``meta["label"]`` if set, else the controller name)
    quantity :
        ``"error"``: bearing error ``phi(k)`` of eq. (7), log scale, one axes, one line per run.
        ``"omega"``: ``|omega_i(k)|`` per agent (paper Fig. 3), one axes per run, n lines each,
        drawn as steps (the input is held over each step).
        ``"speed"``: ``|v_i(k)|`` per agent, one axes per run, n lines each.
        ``"cost"``: per-step cost of eq. (17) (paper Fig. 4), one axes per run with three lines:
        total, bearing part ``phi(k)`` and energy part ``1/2 <W1 v, v> + 1/2 <W2 omega, omega>``
        summed over agents; log scale.
    fig : draw into this figure or subfigure instead of a new one
    title : figure title

    Returns
    -------
    Figure (or the given subfigure).
    """
    if quantity not in QUANTITIES:
        raise InputError(f"unknown quantity {quantity!r} (choose {', '.join(QUANTITIES)})")
    trs = list(trajectories)
    if not trs:
        raise InputError("figure_timeseries needs at least one trajectory")
    if quantity == "error":
        fig = _new_figure(fig, (8.0, 4.0))
        _, height = _size_inches(fig)
        gs = fig.add_gridspec(
            1, 1, left=0.1, right=0.78, top=1.0 - 0.45 / height, bottom=0.55 / height
        )
        ax = fig.add_subplot(gs[0, 0])
        for tr in trs:
            t = tr.step * np.arange(len(tr.bearing_error))
            ax.semilogy(t, _positive(tr.bearing_error), label=_label_of(tr))
        ax.set_xlabel("time t = k eps (s)")
        ax.set_ylabel("bearing error phi (eq. 7)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
        if title:
            ax.set_title(title, fontsize=10)
        return fig
    fig = _new_figure(fig, (8.0, 1.2 + 2.2 * len(trs)))
    _, height = _size_inches(fig)
    gs = fig.add_gridspec(
        len(trs),
        1,
        left=0.1,
        right=0.8,
        top=1.0 - (0.6 if title else 0.3) / height,
        bottom=0.5 / height,
        hspace=0.45,
    )
    axes = [fig.add_subplot(gs[0, 0])]
    axes += [fig.add_subplot(gs[k, 0], sharex=axes[0]) for k in range(1, len(trs))]
    for ax, tr in zip(axes, trs, strict=True):
        t = tr.step * np.arange(tr.n_steps + 1)
        if quantity in ("omega", "speed"):
            u = tr.omega if quantity == "omega" else tr.v
            norms = np.linalg.norm(u, axis=-1)  # (K, n), each held over its step
            norms = np.vstack([norms, norms[-1:]]) if len(norms) else np.zeros((1, u.shape[1]))
            for i in range(norms.shape[1]):
                ax.plot(t, norms[:, i], drawstyle="steps-post", lw=1.0, label=f"agent {i + 1}")
            ax.set_ylabel("|omega_i| (rad/s)" if quantity == "omega" else "|v_i| (m/s)")
        else:
            t = t[:-1]
            bearing = tr.bearing_error[:-1]
            ax.semilogy(t, _positive(bearing + tr.energy), "k-", lw=1.4, label="total")
            ax.semilogy(t, _positive(bearing), "--", lw=1.0, label="bearing part\nphi(k)")
            ax.semilogy(t, _positive(tr.energy), ":", lw=1.2, label="energy part\n1/2<Wu,u>")
            ax.set_ylabel("cost per step")
        ax.set_title(f"{_label_of(tr)} on {tr.scenario}", fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
    for ax in axes[:-1]:
        ax.tick_params(labelbottom=False)
    axes[-1].set_xlabel("time t = k eps (s)")
    handles, labels = axes[0].get_legend_handles_labels()
    if handles:
        axes[0].legend(handles, labels, fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    if title:
        fig.suptitle(title, fontsize=11)
    return fig


# ------------------------------------------------------------------------------------- files
def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", text).strip("-") or "run"


def save_trajectory_figures(
    trajectories: Sequence[Trajectory], scenario: Scenario, out_dir: str | Path
) -> list[Path]:
    """Write the standard figures of one or more runs on ``scenario`` as PNG files.

    Files: ``formation_<label>.png`` per run (desired vs final, and aligned; final only when the
    scenario has no desired configuration), then ``error.png``, ``omega.png``, ``speed.png`` and
    ``cost.png`` with every run.

    Returns
    -------
    The paths written.
    """
    trs = list(trajectories)
    if not trs:
        raise InputError("save_trajectory_figures needs at least one trajectory")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    desired = scenario.target_configuration()
    paths: list[Path] = []
    seen: dict[str, int] = {}
    for tr in trs:
        slug = _slug(_label_of(tr))
        seen[slug] = seen.get(slug, 0) + 1
        if seen[slug] > 1:
            slug = f"{slug}-{seen[slug]}"
        fig = figure_formation(
            desired,
            (tr.positions[-1], tr.rotations[-1]),
            tr.edges,
            title=f"{_label_of(tr)} on {tr.scenario}: final formation after {tr.n_steps} steps",
        )
        path = out / f"formation_{slug}.png"
        fig.savefig(path, dpi=130)
        paths.append(path)
    for quantity in QUANTITIES:
        fig = figure_timeseries(trs, quantity, title=f"{quantity} on {scenario.name}")
        path = out / f"{quantity}.png"
        fig.savefig(path, dpi=130)
        paths.append(path)
    return paths


__all__ = [
    "DESIRED_COLOR",
    "FINAL_COLOR",
    "QUANTITIES",
    "TRIAD_COLORS",
    "apply_similarity",
    "figure_formation",
    "figure_timeseries",
    "plot_formation",
    "save_trajectory_figures",
    "shape_residual",
    "similarity_align",
]
