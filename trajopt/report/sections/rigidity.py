"""Section "Bearing rigidity": Definition 1 and eq. (5) on the paper's graph and ``paper_rigid()``.

A framework is infinitesimally bearing rigid in SE(3) with body-frame bearings iff its
``3m x 6n`` rigidity matrix has rank ``6n - 7`` (3 translations, 1 scaling, 3 coordinated
rotations are the trivial motions). The paper's graph is a tree of 6 edges: rank 12. A
constructed counterexample (one branch doubled) shows that its target is not unique.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import numpy as np

from trajopt.report.config import ReportConfig
from trajopt.report.content import SectionContent
from trajopt.studies.result import FigureSpec
from trajopt.tables import Table, cell_text

__all__ = ["BRANCH", "quiet_scenarios", "section"]

#: Agents (0-based) of the paper's branch 1-5-6-7 that hang off agent 1 through edge 1-5.
BRANCH = (4, 5, 6)


def quiet_scenarios(cfg: ReportConfig):
    """``paper(seed)`` and ``paper_rigid(seed)``, without the non-rigidity warning (the report
    states it)."""
    from trajopt import scenario

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", scenario.NonRigidWarning)
        return scenario.paper(cfg.seed), scenario.paper_rigid(cfg.seed)


def _draw_singular_values(scenarios, reports):
    def draw(fig) -> None:
        ax = fig.add_subplot(1, 1, 1)
        for sc, mk in zip(scenarios, ("o", "s"), strict=True):
            rep = reports[sc.name]
            sv = np.maximum(rep.singular_values, 1e-18)
            ax.semilogy(
                np.arange(1, len(sv) + 1), sv, mk, ms=3.5, label=f"{sc.name}: rank {rep.rank}"
            )
            ax.axhline(rep.tol, lw=0.6, ls=":", color=ax.lines[-1].get_color())
        need = reports[scenarios[0].name].required
        ax.axvline(need + 0.5, color="k", lw=0.8, ls="--", label=f"6n − 7 = {need} (rank needed)")
        ax.set_xlabel("index")
        ax.set_ylabel("singular value of the rigidity matrix")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()

    return draw


def section(cfg: ReportConfig, out_dir: Path) -> SectionContent:
    """Ranks of the rigidity matrices, and a different formation with the same bearings."""
    from trajopt import formation, plots

    sp, sr = quiet_scenarios(cfg)
    rows, reports = [], {}
    for sc in (sp, sr):
        rep = sc.rigidity()
        p, R = sc.target_configuration()
        B = formation.rigidity_matrix(p, R, sc.edges)
        T = formation.trivial_motions(p, R)
        null_err = float(np.abs(B @ T).max() / max(1e-300, np.abs(B).max()))
        sv = rep.singular_values
        nz = sv[sv > rep.tol]
        reports[sc.name] = rep
        rows.append(
            [
                sc.name,
                sc.n,
                sc.m,
                rep.rank,
                rep.required,
                rep.deficit,
                2 * sc.m,
                rep.rigid,
                float(nz.min()) if nz.size else None,
                null_err,
                ", ".join(str(a + 1) for a in rep.underdetermined_agents) or "none",
            ]
        )
    p, R = sp.target_configuration()
    q = p.copy()
    branch = list(BRANCH)
    q[branch] = p[0] + 2.0 * (p[branch] - p[0])
    err = float(formation.bearing_error(q, R, sp.edges, sp.desired_bearings))
    resid = plots.shape_residual(q, p)
    rp, rr = reports[sp.name], reports[sr.name]
    c = SectionContent(template="rigidity")
    c.findings = [
        f"The paper's graph ({sp.m} edges) has rigidity rank {rp.rank} of the {rp.required} "
        f"needed, so its bearings fix every edge's direction but not its length.",
        f"Doubling its branch 1-5-6-7 keeps every bearing (error {cell_text(err)}) but changes the "
        f"shape (residual {resid:.2f}): the paper's target formation is not unique.",
        f"paper_rigid() ({sr.m} edges) has rank {rr.rank} of {rr.required} and is "
        f"{'rigid' if rr.rigid else 'NOT rigid'}.",
    ]
    c.data = {
        "m": sp.m,
        "rank": rp.rank,
        "required": rp.required,
        "rigid_m": sr.m,
        "rigid_rank": rr.rank,
        "error": f"{err:.1e}",
        "residual": f"{resid:.2f}",
        "silent": ", ".join(str(a + 1) for a in rp.underdetermined_agents) or "none",
    }
    c.add_table(
        Table(
            "Rigidity of the desired formations",
            [
                "scenario",
                "n",
                "edges m",
                "rank",
                "required 6n-7",
                "deficit",
                "bound 2m",
                "rigid",
                "smallest nonzero sing. value",
                "|B T| / |B| (trivial motions)",
                "agents with < 2 non-parallel bearings",
            ],
            rows,
            caption="Rank threshold: 1e-9 times the largest singular value. Agents are numbered "
            "1..n, as in the paper and the figures (library messages count from 0).",
            csv="rigidity.csv",
            key="rigidity",
        )
    )
    c.add_figure(
        FigureSpec(
            "singular_values",
            _draw_singular_values((sp, sr), reports),
            "Singular values of the 3m × 6n rigidity matrix at the desired formation (floored "
            f"at 1e-18; dotted: rank thresholds). The paper's graph has {rp.rank} nonzero "
            f"singular values, paper_rigid() has {rr.rank}; the 7 trivial motions remain.",
            size=(6.0, 3.2),
        )
    )

    def draw_branch(fig, q=q, R=R) -> None:
        plots.figure_formation(
            sp.target_configuration(),
            (q, R),
            sp.edges,
            fig=fig,
            note=False,
            final_label="branch doubled",
            final_title="desired and branch 1-5-6-7 doubled (constructed, not simulated)",
        )

    c.add_figure(
        FigureSpec(
            "branch_doubled",
            draw_branch,
            "The paper's desired formation (red) and the formation with the branch 1-5-6-7 "
            f"doubled (blue): every bearing agrees (bearing error {err:.1e}) but the shapes "
            f"differ (residual {resid:.2f} after similarity alignment, right panel).",
            size=(6.5, 3.6),
        )
    )
    summary: dict[str, Any] = {
        name: {
            "rank": rep.rank,
            "required": rep.required,
            "deficit": rep.deficit,
            "rigid": rep.rigid,
            "underdetermined_agents_1based": [a + 1 for a in rep.underdetermined_agents],
        }
        for name, rep in reports.items()
    }
    c.summary = summary | {"reshaped_bearing_error": err, "reshaped_shape_residual": resid}
    return c
