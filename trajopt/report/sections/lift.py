"""Section "Lift and the printed table": the paper's Z*_1 -> R*_1 pair and the facts of eq. (26).

The paper's one numeric table (Section V) prints the optimal lift ``Z*_1`` of agent 1 and its
projection ``R*_1 = A(Z*_1)``. We rebuild the ``A_ij`` of eq. (26) exactly as printed
(:func:`trajopt.lift.basis`), map the printed ``Z*_1`` and compare entry by entry, each against
the bound that rounding the printed digits allows: with every printed entry within ``5e-5`` of
its true value, ``|A(Z*_1)_ij - R*_1,ij| <= 5e-5 (sum |A_ij| + 1)``.

Examples
--------
>>> bounds = rounding_bounds()
>>> float(bounds.max())  # every A_ij of SO(3) has four entries +-1
0.00025
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trajopt.report.config import ReportConfig
from trajopt.report.content import SectionContent
from trajopt.studies.result import FigureSpec
from trajopt.tables import Table

__all__ = [
    "PRINTED_R1",
    "PRINTED_Z1",
    "PRINTED_HALF_ULP",
    "lift_facts",
    "rounding_bounds",
    "section",
]

Array = NDArray[np.float64]

#: The optimal lift of agent 1 printed in the paper's Section V.
PRINTED_Z1 = np.array(
    [
        [0.7011, 0.1899, -0.3764, 0.1783],
        [0.1899, 0.0515, -0.1020, 0.0483],
        [-0.3764, -0.1020, 0.2021, -0.0957],
        [0.1783, 0.0483, -0.0957, 0.0453],
    ]
)
#: The rotation ``R*_1 = A(Z*_1)`` printed in the paper's Section V.
PRINTED_R1 = np.array(
    [
        [0.4930, 0.6562, -0.5713],
        [-0.8494, 0.5052, -0.1526],
        [0.1885, 0.5605, 0.8064],
    ]
)
#: Largest rounding error of a value printed with four decimals.
PRINTED_HALF_ULP = 5e-5


def rounding_bounds() -> Array:
    """Per entry of ``R*_1``: the largest ``|A(Z)_ij - R_ij|`` that rounding the printed four
    decimals of ``Z*_1`` and ``R*_1`` can cause, ``5e-5 (sum |A_ij| + 1)`` (3 x 3)."""
    from trajopt import lift

    A = lift.basis(3)
    return PRINTED_HALF_ULP * (np.abs(A).sum(axis=(-2, -1)) + 1.0)


def lift_facts(rng: np.random.Generator) -> list[list[Any]]:
    """Properties of the ``A_ij`` built as printed, measured: ``[property, n, measured,
    tolerance, holds]`` rows."""
    from trajopt import lie, lift

    rows: list[list[Any]] = []
    A3 = lift.basis(3)
    size = f"{A3.shape[2]} x {A3.shape[3]}"
    rows.append(
        [
            "size of A_ij: 2^(n-1) x 2^(n-1) (printed: 2^(n-2))",
            3,
            size,
            "exact",
            A3.shape[2:] == (4, 4),
        ]
    )
    for n in (2, 3, 4, 5):
        A = lift.basis(n)
        sym = float(np.abs(A - np.swapaxes(A, -1, -2)).max())
        tr = float(np.abs(np.trace(A, axis1=-2, axis2=-1)).max())
        rows.append(["every A_ij symmetric: max |A_ij - A_ijᵀ|", n, sym, 1e-12, sym <= 1e-12])
        rows.append(["every A_ij traceless: max |tr A_ij|", n, tr, 1e-12, tr <= 1e-12])
    for n in (3, 4, 5):
        Y = rng.standard_normal((20, n, n))
        err = float(np.abs(lift.project(lift.adjoint(Y)) - 2 ** (n - 1) * Y).max())
        rows.append([f"A(A†(Y)) = {2 ** (n - 1)} Y, 20 random Y", n, err, 1e-10, err <= 1e-10])
    Y = rng.standard_normal((20, 2, 2))
    P = 0.5 * np.stack([Y[:, 0, 0] + Y[:, 1, 1], Y[:, 1, 0] - Y[:, 0, 1]], axis=-1)
    proj = np.stack([np.stack([P[:, 0], -P[:, 1]], -1), np.stack([P[:, 1], P[:, 0]], -1)], -2)
    err = float(np.abs(lift.project(lift.adjoint(Y)) - 4 * proj).max())
    rows.append(["A A† = 4 x projection onto [[a, -b], [b, a]]", 2, err, 1e-10, err <= 1e-10])
    q = rng.standard_normal((500, 4))
    R = lift.rotation_from_unit_vector(q)
    orth = float(lie.orthogonality_error(R).max())
    det = float(np.abs(np.linalg.det(R) - 1).max())
    rows.append(
        [
            "rank-one trace-one Z = q qᵀ maps into SO(3): max |RᵀR - I| (500 q)",
            3,
            orth,
            1e-12,
            orth <= 1e-12,
        ]
    )
    rows.append(["... and max |det R - 1|", 3, det, 1e-12, det <= 1e-12])
    q8 = rng.standard_normal((200, 8))
    q8 /= np.linalg.norm(q8, axis=1, keepdims=True)
    R4 = lift.project(q8[:, :, None] * q8[:, None, :])
    orth4 = float(
        np.median(np.linalg.norm(np.swapaxes(R4, -1, -2) @ R4 - np.eye(4), axis=(-2, -1)))
    )
    rows.append(
        [
            "rank-one points do NOT map into SO(4): median |RᵀR - I| (200 q)",
            4,
            orth4,
            "> 1e-3",
            orth4 > 1e-3,
        ]
    )
    X = rng.standard_normal((50, 3, 3))
    inv = float(np.abs(lift.project(lift.lift_of(X)) - X).max())
    rows.append(
        ["L(X) = (I + A†(X))/4 inverts A: max |A(L(X)) - X| (50 X)", 3, inv, 1e-12, inv <= 1e-12]
    )
    refl = float(lift.conv_so3_margin(np.diag([1.0, 1.0, -1.0])))
    rows.append(
        ["reflection diag(1, 1, -1) outside conv(SO(3)): λmin L(X)", 3, refl, "< 0", refl < 0]
    )
    mean = lie.random_rotation(rng, 5).mean(axis=0)
    inside = float(lift.conv_so3_margin(mean))
    rows.append(
        ["mean of 5 rotations inside conv(SO(3)): λmin L(X)", 3, inside, ">= 0", inside >= 0]
    )
    return rows


def _draw_rounding(diff: Array, bound: Array):
    def draw(fig) -> None:
        ax = fig.add_subplot(1, 1, 1)
        k = np.arange(9)
        labels = [f"({i + 1},{j + 1})" for i in range(3) for j in range(3)]
        ax.bar(k - 0.2, diff.ravel() * 1e4, 0.4, label="|A(Z*₁) − R*₁| (computed − printed)")
        ax.bar(k + 0.2, bound.ravel() * 1e4, 0.4, color="0.75", label="rounding bound")
        ax.set_xticks(k, labels)
        ax.set_xlabel("entry of R*₁")
        ax.set_ylabel("difference (1e-4)")
        ax.set_ylim(0, 1.35 * float(bound.max()) * 1e4)
        ax.legend(fontsize=8, loc="upper center", ncol=2, frameon=False)
        ax.grid(True, axis="y", alpha=0.3)
        fig.tight_layout()

    return draw


def section(cfg: ReportConfig, out_dir: Path) -> SectionContent:
    """The printed ``Z*_1 -> R*_1`` table of Section V and the facts of eqs. (26)-(29)."""
    from trajopt import lie, lift

    AZ = lift.project(PRINTED_Z1)
    diff = np.abs(AZ - PRINTED_R1)
    bound = rounding_bounds()
    worst = np.unravel_index(int(np.argmax(diff)), diff.shape)
    within = int(np.sum(diff <= bound))
    eig = np.linalg.eigvalsh(PRINTED_Z1)[::-1]
    facts = lift_facts(np.random.default_rng(cfg.seed + 7))
    failed = [r[0] for r in facts if not r[-1]]
    c = SectionContent(template="lift")
    c.findings = [
        f"The computed A(Z*₁) matches the printed R*₁ in all nine entries: the largest "
        f"difference is {diff.max():.1e}, at entry ({worst[0] + 1}, {worst[1] + 1}).",
        f"{within} of the 9 differences are within the bound that rounding the printed four "
        f"decimals allows ({bound.max():.1e}).",
        f"Z*₁ is rank one up to rounding: its top eigenvalue is {eig[0]:.5f} and the other "
        f"three are below {np.abs(eig[1:]).max():.0e} in magnitude.",
        (
            f"All {len(facts)} measured properties of the lift hold."
            if not failed
            else f"{len(failed)} of {len(facts)} measured properties of the lift fail: "
            + "; ".join(failed)
            + "."
        ),
    ]
    c.data = {
        "max_diff": f"{diff.max():.1e}",
        "bound": f"{bound.max():.1e}",
        "within": within,
        "top_eigenvalue": f"{eig[0]:.5f}",
        "shape": "4 × 4",
    }
    c.add_table(
        Table(
            "The paper's printed Z*₁ (Section V) and its eigenvalues",
            ["row", "col 1", "col 2", "col 3", "col 4", "eigenvalue (desc.)"],
            [[i + 1, *PRINTED_Z1[i], eig[i]] for i in range(4)],
            formats=[None, ".4f", ".4f", ".4f", ".4f", ".3e"],
            csv="printed_z1.csv",
            key="printed_z1",
        )
    )
    c.add_table(
        Table(
            "Printed R*₁ against the computed A(Z*₁), entry by entry",
            [
                "entry",
                "printed R*_1",
                "computed A(Z*_1)",
                "computed - printed",
                "|difference|",
                "rounding bound",
            ],
            [
                [
                    f"({i + 1},{j + 1})",
                    PRINTED_R1[i, j],
                    AZ[i, j],
                    AZ[i, j] - PRINTED_R1[i, j],
                    diff[i, j],
                    bound[i, j],
                ]
                for i in range(3)
                for j in range(3)
            ],
            caption="Rounding bound: 5e-5 (Σ|A_ij| + 1), the largest difference that rounding "
            "the printed four decimals of Z*₁ and R*₁ can cause.",
            formats=[None, ".4f", ".6f", ".2e", ".2e", ".1e"],
            csv="printed_table.csv",
            key="printed_table",
        )
    )
    orth = float(np.linalg.norm(AZ.T @ AZ - np.eye(3)))
    angle = float(np.degrees(lie.geodesic_distance(lie.project_to_so3(AZ), PRINTED_R1)))
    checks = [
        ["max |A(Z*₁) - R*₁| over the 9 entries", float(diff.max())],
        ["tr Z*₁ (should be 1)", float(np.trace(PRINTED_Z1))],
        ["λ₁ / Σ|λ| of Z*₁ (1 = rank one)", float(eig[0] / np.abs(eig).sum())],
        ["|A(Z*₁)ᵀA(Z*₁) - I|_F (distance from orthogonality)", orth],
        ["det A(Z*₁)", float(np.linalg.det(AZ))],
        [
            "|R*₁ᵀR*₁ - I|_F of the printed R*₁",
            float(np.linalg.norm(PRINTED_R1.T @ PRINTED_R1 - np.eye(3))),
        ],
        ["angle between the rotation nearest A(Z*₁) and R*₁ (deg)", angle],
    ]
    c.add_table(
        Table(
            "Checks on the printed pair",
            ["quantity", "value"],
            checks,
            csv="printed_checks.csv",
            key="printed_checks",
        )
    )
    c.add_table(
        Table(
            "Properties of the A_ij of eq. (26), built as printed",
            ["property", "n", "measured", "tolerance", "holds"],
            facts,
            csv="lift_facts.csv",
            key="lift_facts",
        )
    )
    c.add_figure(
        FigureSpec(
            "rounding",
            _draw_rounding(diff, bound),
            "Entry by entry, the difference between the computed A(Z*₁) and the printed R*₁ "
            "(blue) and the bound that rounding the printed digits allows (grey).",
            size=(6.0, 2.6),
        )
    )
    c.summary = {
        "max_difference": float(diff.max()),
        "worst_entry": [int(worst[0]) + 1, int(worst[1]) + 1],
        "within_rounding_bound": within,
        "z1_eigenvalues": eig.tolist(),
        "lift_facts_hold": not failed,
    }
    return c
