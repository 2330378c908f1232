"""The studies' figures: each function returns ``draw(fig)`` for a
:class:`~trajopt.studies.result.FigureSpec`, drawing onto an empty matplotlib Figure (or
SubFigure) from the records alone."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from trajopt.runs import RunRecord
from trajopt.studies.common import COLORS, MARKERS
from trajopt.studies.outcomes import SUCCESS_TOL

__all__ = ["draw_error_curves", "draw_final_errors", "draw_horizon"]

#: ``(method label, class, record)`` of one Monte Carlo run.
McRun = tuple[str, str, RunRecord]


def draw_horizon(
    records: Sequence[RunRecord],
    scenarios: Sequence[tuple[str, int]],
    methods: Sequence[str],
    horizons: Sequence[int],
) -> Callable:
    """Closed-loop cost, steps to 1e-6, energy and time per step against H: colour per
    controller, marker per scenario; hollow markers for runs that did not reach 1e-6."""
    ok = [r for r in records if r.ok]

    def draw(sub) -> None:
        axes = sub.subplots(2, 2).ravel()
        panels = (
            ("total_cost", "closed-loop total cost (eq. (17))", False),
            ("steps_to_1e_6", "steps to bearing error < 1e-6", False),
            ("energy", "energy part of the cost", False),
            ("median_step_s", "time per step [s] (median; dashed: worst)", True),
        )
        for ax, (key, label, log_y) in zip(axes, panels, strict=True):
            for k, (name, seed) in enumerate(scenarios):
                for m in methods:
                    rs = sorted(
                        (
                            r
                            for r in ok
                            if (r.spec.scenario, r.spec.seed, r.spec.controller) == (name, seed, m)
                        ),
                        key=lambda r: r.spec.horizon,
                    )
                    ys_all = [
                        r.steps_run
                        if key == "steps_to_1e_6" and r.steps_to_1e_6 is None  # drawn at its cap
                        else getattr(r, key)
                        for r in rs
                    ]
                    keep = [(r.spec.horizon, y, r) for r, y in zip(rs, ys_all, strict=True)]
                    keep = [(x, y, r) for x, y, r in keep if y is not None]
                    if not keep:
                        continue
                    xs = [x for x, _, _ in keep]
                    ys = [y for _, y, _ in keep]
                    color = COLORS.get(m, "k")
                    marker = MARKERS[k % len(MARKERS)]
                    ax.plot(
                        xs,
                        ys,
                        marker=marker,
                        color=color,
                        lw=1.2,
                        ms=4,
                        label=f"{m}, {name} s{seed}",
                    )
                    late = [(x, y) for x, y, r in keep if r.steps_to_1e_6 is None]
                    if late:  # hollow: the run did not reach 1e-6 within its cap
                        ax.plot(
                            [x for x, _ in late],
                            [y for _, y in late],
                            ls="none",
                            marker=marker,
                            ms=4,
                            color=color,
                            mfc="white",
                        )
                    if key == "median_step_s":
                        ax.plot(
                            xs, [r.max_step_s for _, _, r in keep], ls="--", color=color, lw=0.8
                        )
            ax.set_xscale("log")
            ax.set_xticks(list(horizons))
            ax.set_xticklabels([str(h) for h in horizons])
            ax.minorticks_off()
            if log_y:
                ax.set_yscale("log")
            ax.set_xlabel("horizon H", fontsize=8)
            ax.set_title(label, fontsize=8.5)
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.3)
        handles, labels = axes[0].get_legend_handles_labels()
        if handles:
            sub.legend(handles, labels, loc="lower center", ncol=3, fontsize=6.5, frameon=False)
        sub.subplots_adjust(left=0.09, right=0.98, top=0.95, bottom=0.17, hspace=0.42, wspace=0.25)

    return draw


def draw_final_errors(
    runs: Sequence[McRun], classes: Sequence[str], labels: Sequence[str]
) -> Callable:
    """Final bearing error of every run, per class and method (log scale, quartile boxes, the
    success threshold dotted)."""
    ok = [(m, c, r) for m, c, r in runs if r.ok and r.final_error is not None]

    def draw(sub) -> None:
        axes = np.atleast_1d(sub.subplots(1, len(classes), sharey=True))
        rng = np.random.default_rng(0)  # jitter of the points only
        lows = [r.final_error for _, _, r in ok if r.final_error > 0]
        floor = 10 ** math.floor(math.log10(min(lows))) if lows else 1e-12
        for ax, cls in zip(axes, classes, strict=True):
            data = []
            for k, lab in enumerate(labels):
                ys = np.array([max(r.final_error, floor) for m, c, r in ok if (m, c) == (lab, cls)])
                data.append(ys)
                if ys.size:
                    xs = k + 0.12 * rng.uniform(-1, 1, ys.size)
                    ax.scatter(xs, ys, s=6, color=COLORS.get(lab, "k"), alpha=0.6, lw=0)
            ax.boxplot(
                [d if d.size else np.array([np.nan]) for d in data],
                positions=range(len(labels)),
                widths=0.5,
                showfliers=False,
                medianprops={"color": "k"},
            )
            ax.axhline(SUCCESS_TOL, color="k", ls=":", lw=0.8)
            ax.set_yscale("log")
            ax.set_xticks(range(len(labels)))
            ax.set_xticklabels(labels, rotation=40, ha="right", fontsize=7)
            ax.set_title(cls, fontsize=9)
            ax.tick_params(axis="y", labelsize=7)
            ax.grid(alpha=0.3, axis="y")
        axes[0].set_ylabel("final bearing error phi", fontsize=8)
        sub.subplots_adjust(left=0.1, right=0.98, top=0.92, bottom=0.2, wspace=0.08)

    return draw


def draw_error_curves(
    runs: Sequence[McRun], classes: Sequence[str], labels: Sequence[str]
) -> Callable:
    """Bearing error against the step: median over the runs of each class and method, band from
    the 10% to the 90% quantile (a stopped run holds its last value)."""
    ok = [(m, c, r) for m, c, r in runs if r.ok and r.error_series]

    def draw(sub) -> None:
        axes = np.atleast_1d(sub.subplots(1, len(classes), sharey=True))
        for ax, cls in zip(axes, classes, strict=True):
            for lab in labels:
                series = [list(r.error_series) for m, c, r in ok if (m, c) == (lab, cls)]
                if not series:
                    continue
                K = max(len(s) for s in series)
                M = np.array([s + [s[-1]] * (K - len(s)) for s in series], dtype=float)
                M = np.maximum(M, 1e-12)
                color = COLORS.get(lab, "k")
                ax.plot(np.median(M, axis=0), color=color, lw=1.2, label=lab)
                lo, hi = np.quantile(M, 0.1, axis=0), np.quantile(M, 0.9, axis=0)
                ax.fill_between(np.arange(K), lo, hi, color=color, alpha=0.12, lw=0)
            ax.axhline(SUCCESS_TOL, color="k", ls=":", lw=0.8)
            ax.set_yscale("log")
            ax.set_xlabel("step k", fontsize=8)
            ax.set_title(cls, fontsize=9)
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.3)
        axes[0].set_ylabel("bearing error phi", fontsize=8)
        axes[0].legend(fontsize=6.5, frameon=False)
        sub.subplots_adjust(left=0.1, right=0.98, top=0.92, bottom=0.14, wspace=0.08)

    return draw
