"""Section "Errata and deviations": the rows of ``errata.toml`` with their computed checks.

``errata.toml`` (package data) holds one ``[[erratum]]`` per place of the paper that trajopt does
not use as printed: ``where`` (plain text), ``printed``, ``used``, ``why`` (Typst markup with
math) and optionally ``check``, the name of a check in :data:`CHECKS` computed while the report
is built and appended to ``why``.

Examples
--------
>>> rows = load_errata()
>>> rows[0]["where"]
'Sec. II-B, before eq. (26)'
>>> sorted(CHECKS)
['feasibility_trap', 'lift_size']
"""

from __future__ import annotations

import tomllib
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from trajopt.errors import InputError
from trajopt.report.config import ReportConfig
from trajopt.report.content import SectionContent
from trajopt.tables import Table

__all__ = ["CHECKS", "ERRATA_FIELDS", "load_errata", "section"]

#: Fields of an erratum: required, then optional.
ERRATA_FIELDS = ("where", "printed", "used", "why", "check")
_REQUIRED = ERRATA_FIELDS[:4]


def _lift_size() -> str:
    from trajopt import lift

    shape = lift.basis(3).shape
    return f"Measured: trajopt.lift.basis(3) has shape {shape}."


def _trap_numbers() -> tuple[np.ndarray, float]:
    """Singular values of the printed first-order step ``I + eps hat(omega)`` (eps = 0.1,
    ``|omega| = 1``) and the smallest eigenvalue of its lift (negative: outside conv(SO(3)))."""
    from trajopt import lie, lift

    X = np.eye(3) + 0.1 * lie.hat(np.array([1.0, 0.0, 0.0]))
    return np.linalg.svd(X, compute_uv=False), float(lift.conv_so3_margin(X))


def _feasibility_trap() -> str:
    sv, margin = _trap_numbers()
    return (
        f"Measured for ε = 0.1, |ω| = 1: singular values {', '.join(f'{s:.6f}' for s in sv)}; "
        f"λmin of the lift L(X) = {margin:.2e} < 0."
    )


#: Checks an erratum may name: each returns one plain sentence of measured numbers.
CHECKS: dict[str, Callable[[], str]] = {
    "lift_size": _lift_size,
    "feasibility_trap": _feasibility_trap,
}


def load_errata(text: str | None = None) -> list[dict[str, str]]:
    """The errata rows of ``errata.toml`` (or of the TOML ``text``), checked.

    Raises
    ------
    InputError
        naming the row and the key at fault: a missing or empty field, an unknown key, a value
        that is not a string, or an unknown check.
    """
    if text is None:
        text = (resources.files("trajopt.report") / "errata.toml").read_text(encoding="utf-8")
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"errata.toml: {exc}") from None
    extra = set(doc) - {"erratum"}
    if extra:
        raise InputError(f"errata.toml: unknown top-level key {sorted(extra)[0]!r}")
    rows = doc.get("erratum", [])
    if not rows:
        raise InputError("errata.toml: no [[erratum]] rows")
    for k, row in enumerate(rows, start=1):
        name = f"errata.toml, erratum {k}"
        for key, value in row.items():
            if key not in ERRATA_FIELDS:
                raise InputError(f"{name}: unknown key {key!r} ({', '.join(ERRATA_FIELDS)})")
            if not isinstance(value, str) or not value.strip():
                raise InputError(f"{name}: {key!r} must be a non-empty string")
        for key in _REQUIRED:
            if key not in row:
                raise InputError(f"{name}: missing key {key!r}")
        if "check" in row and row["check"] not in CHECKS:
            raise InputError(
                f"{name}: unknown check {row['check']!r} (checks: {', '.join(sorted(CHECKS))})"
            )
    return rows


def section(cfg: ReportConfig, out_dir: Path) -> SectionContent:
    """Every printed formula trajopt does not use as printed, what it uses and why."""
    rows: list[dict[str, Any]] = []
    for row in load_errata():
        checked = CHECKS[row["check"]]() if "check" in row else ""
        rows.append({k: row[k] for k in _REQUIRED} | {"measured": checked})
    n_checks = sum(bool(r["measured"]) for r in rows)
    sv, _ = _trap_numbers()
    c = SectionContent(template="errata")
    c.findings = [
        f"{len(rows)} places of the paper are not used as printed; each row says what trajopt "
        "uses instead and why.",
        f"The printed first-order attitude step leaves conv(SO(3)) for every ω ≠ 0: at "
        f"ε|ω| = 0.1 its largest singular value is {sv[0]:.6f} > 1, so as printed only ω = 0 "
        "is feasible.",
    ]
    c.data = {"rows": rows, "checks": n_checks}
    c.csv_only.append(
        Table(
            "Errata and deviations from the printed paper",
            ["where", "paper prints", "we use", "why", "measured"],
            [[r["where"], r["printed"], r["used"], r["why"], r["measured"]] for r in rows],
            caption="Typst markup: math between $...$.",
            csv="errata.csv",
            key="errata",
        )
    )
    c.summary = {"rows": len(rows), "computed_checks": n_checks}
    return c
