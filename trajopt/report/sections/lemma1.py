"""Section "Lemma 1": the SDP of eq. (16) against the top eigenvector of ``A^dagger(C)``.

Lemma 1 says ``max <C, R>`` over conv(SO(3)) is the linear SDP ``max <A^dagger(C), Z>`` over
``Z >= 0, tr Z = 1``, whose optimum ``lambda_max(A^dagger(C))`` is attained at ``eta eta^T``;
the Corollary: the optimum is unique iff ``lambda_max`` is simple. On random instances we solve
each both ways (cvxpy and Clarabel; the eigenvector), with an SVD Procrustes solution as a third,
independent oracle, and time both.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from trajopt.report.config import ReportConfig
from trajopt.report.content import SectionContent
from trajopt.studies.result import FigureSpec
from trajopt.tables import Table

__all__ = ["procrustes", "random_cost", "section"]

Array = NDArray[np.float64]


def random_cost(rng: np.random.Generator, k: int) -> tuple[str, Array]:
    """Instance ``k``: a Gaussian ``C`` (even ``k``) or the cost of eq. (11) of 2 to 4 noisy
    bearings (odd ``k``); returns (kind, C)."""
    from trajopt import attitude, lie

    if k % 2 == 0:
        return "gaussian C", rng.standard_normal((3, 3))
    m = int(rng.integers(2, 5))
    bstar = rng.standard_normal((m, 3))
    bstar /= np.linalg.norm(bstar, axis=1, keepdims=True)
    R = lie.random_rotation(rng)
    pbar = bstar @ R.T + 0.2 * rng.standard_normal((m, 3))
    pbar /= np.linalg.norm(pbar, axis=1, keepdims=True)
    return f"bearings (k={m})", attitude.alignment_cost(pbar, bstar)


def procrustes(C: Array) -> Array:
    """``argmax <C, R>`` over SO(3) by the SVD (Wahba's problem)."""
    U, _, Vt = np.linalg.svd(C)
    return U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt


def _instances(cfg: ReportConfig) -> list[dict]:
    from trajopt import attitude

    rng = np.random.default_rng(cfg.seed + 101)
    attitude.maximize_alignment(np.eye(3), method="sdp")  # compile the DPP problem once
    recs = []
    for k in range(int(cfg.lemma_instances)):
        kind, C = random_cost(rng, k)
        t0 = time.perf_counter()
        e = attitude.maximize_alignment(C, method="eig")
        t1 = time.perf_counter()
        s = attitude.maximize_alignment(C, method="sdp")
        t2 = time.perf_counter()
        recs.append(
            {
                "instance": k,
                "kind": kind,
                "value_eig": float(e.value),
                "value_sdp": float(s.value),
                "value_gap": abs(float(s.value) - float(e.value)),
                "dual_gap": abs(float(s.dual) - float(e.value)),
                "rotation_gap": float(np.linalg.norm(s.rotation - e.rotation)),
                "procrustes_gap": float(np.linalg.norm(e.rotation - procrustes(C))),
                "eigengap": float(e.eigengap),
                "unique": bool(e.unique),
                "sdp_status": str(s.status),
                "sdp_rank": int(s.rank),
                "time_eig_s": t1 - t0,
                "time_sdp_s": t2 - t1,
            }
        )
    return recs


def _degenerate() -> dict:
    from trajopt import attitude, lie

    C = -np.eye(3)
    e = attitude.maximize_alignment(C, method="eig")
    s = attitude.maximize_alignment(C, method="sdp")
    return {
        "eigenvalues": np.asarray(e.eigenvalues).tolist(),
        "eigengap": float(e.eigengap),
        "unique": bool(e.unique),
        "eig_angle_deg": float(np.degrees(lie.rotation_angle(e.rotation))),
        "sdp_status": str(s.status),
        "sdp_rank": int(s.rank),
        "value_eig": float(e.value),
        "value_sdp": float(s.value),
        "sdp_rounded_angle_deg": float(np.degrees(lie.rotation_angle(s.rotation))),
    }


def _draw(vg: Array, te: Array, ts: Array):
    def draw(fig) -> None:
        gs = fig.add_gridspec(1, 2, left=0.09, right=0.98, bottom=0.15, top=0.9, wspace=0.3)
        ax = fig.add_subplot(gs[0, 0])
        ax.semilogy(np.maximum(vg, 1e-17), ".", ms=4)
        ax.axhline(1e-6, color="r", lw=0.8, ls="--", label="1e-6")
        ax.set_xlabel("instance")
        ax.set_ylabel("|value_sdp − value_eig|")
        ax.set_title("value gap (floored at 1e-17)", fontsize=9)
        ax.legend(fontsize=7)
        ax = fig.add_subplot(gs[0, 1])
        ax.boxplot([te * 1e3, ts * 1e3], tick_labels=["eigenvector", "SDP (Clarabel)"])
        ax.set_yscale("log")
        ax.set_ylabel("time per instance (ms)")
        ax.set_title("solve time", fontsize=9)

    return draw


def section(cfg: ReportConfig, out_dir: Path) -> SectionContent:
    """Lemma 1 and its Corollary on ``cfg.lemma_instances`` random instances and on ``C = -I``."""
    recs = _instances(cfg)
    N = len(recs)
    vg = np.array([r["value_gap"] for r in recs])
    uniq = [r for r in recs if r["unique"]]
    rg = np.array([r["rotation_gap"] for r in uniq]) if uniq else np.array([np.nan])
    te = np.array([r["time_eig_s"] for r in recs])
    ts = np.array([r["time_sdp_s"] for r in recs])
    optimal = sum(r["sdp_status"] == "optimal" for r in recs)
    summary = {
        "instances": N,
        "max_value_gap": float(vg.max()),
        "median_value_gap": float(np.median(vg)),
        "max_dual_gap": float(max(r["dual_gap"] for r in recs)),
        "unique_instances": len(uniq),
        "max_rotation_gap_unique": float(np.max(rg)),
        "max_procrustes_gap": float(max(r["procrustes_gap"] for r in recs)),
        "sdp_optimal": int(optimal),
        "sdp_rank_one": int(sum(r["sdp_rank"] == 1 for r in recs)),
        "median_time_eig_s": float(np.median(te)),
        "median_time_sdp_s": float(np.median(ts)),
        "time_ratio_sdp_over_eig": float(np.median(ts) / np.median(te)),
    }
    deg = _degenerate()
    c = SectionContent(template="lemma1")
    c.findings = [
        f"On {N} random instances the SDP optimum of eq. (16) equals λmax(A†(C)) to within "
        f"{summary['max_value_gap']:.1e}.",
        f"Where the optimum is unique ({len(uniq)} of {N}), the SDP's rotation is within "
        f"{summary['max_rotation_gap_unique']:.1e} of the eigenvector's, and the eigenvector's "
        f"within {summary['max_procrustes_gap']:.1e} of the SVD Procrustes rotation.",
        f"The eigenvector was {summary['time_ratio_sdp_over_eig']:.0f} times faster than the "
        "SDP (medians of single calls).",
    ]
    c.data = {
        "instances": N,
        "unique": len(uniq),
        "eigenvalues": ", ".join(f"{x:.4g}" for x in deg["eigenvalues"]),
        "sdp_rank": deg["sdp_rank"],
    }
    c.csv_only.append(
        Table(
            "Lemma 1 instances",
            list(recs[0]),
            [list(r.values()) for r in recs],
            csv="lemma1_instances.csv",
            key="instances",
        )
    )
    c.add_table(
        Table(
            f"SDP against eigenvector on {N} random instances",
            ["quantity", "value"],
            [
                ["instances", N],
                ["max |value_sdp - value_eig|", summary["max_value_gap"]],
                ["median |value_sdp - value_eig|", summary["median_value_gap"]],
                ["max |SDP dual - value_eig|", summary["max_dual_gap"]],
                ["instances with a unique optimum (Corollary)", len(uniq)],
                ["max |R_sdp - R_eig|_F where unique", summary["max_rotation_gap_unique"]],
                ["max |R_eig - R_Procrustes|_F", summary["max_procrustes_gap"]],
                ["SDP status optimal", f"{optimal} of {N}"],
                ["SDP solution Z numerically rank one", f"{summary['sdp_rank_one']} of {N}"],
                ["median time, eigenvector (s)", summary["median_time_eig_s"]],
                ["median time, SDP (s)", summary["median_time_sdp_s"]],
                ["time ratio SDP / eigenvector (medians)", summary["time_ratio_sdp_over_eig"]],
            ],
            note="One row per instance: lemma1_instances.csv beside this PDF.",
            key="summary",
        )
    )
    c.csv_only.append(
        Table(
            "Lemma 1 summary",
            ["quantity", "value"],
            [list(kv) for kv in summary.items()],
            csv="lemma1.csv",
            key="summary_csv",
        )
    )
    c.add_table(
        Table(
            "Lemma 1 on C = -I",
            ["quantity", "value"],
            [
                ["eigenvalues of A†(-I) (ascending)", c.data["eigenvalues"]],
                ["eigengap λ₁ - λ₂", deg["eigengap"]],
                ["unique (Corollary)", deg["unique"]],
                [
                    "optimal value: eigenvector / SDP",
                    f"{deg['value_eig']:.9f} / {deg['value_sdp']:.9f}",
                ],
                ["rotation angle of the eigenvector answer (deg)", deg["eig_angle_deg"]],
                ["SDP status; numerical rank of its Z", f"{deg['sdp_status']}; {deg['sdp_rank']}"],
                ["rotation angle of the SDP answer, rounded (deg)", deg["sdp_rounded_angle_deg"]],
            ],
            csv="lemma1_degenerate.csv",
            key="degenerate",
        )
    )
    c.add_figure(
        FigureSpec(
            "gaps",
            _draw(vg, te, ts),
            f"Lemma 1 on {N} random instances. Left: gap between the SDP optimum of eq. (16) "
            "and λmax(A†(C)). Right: wall time per instance of the two methods.",
            size=(6.5, 2.9),
        )
    )
    c.summary = {**summary, "degenerate": deg}
    return c
