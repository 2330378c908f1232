"""What produced a result: the library's code fingerprint and the versions of its stack.

Stored with study runs, sweep results, benchmark files and printed on report title pages, so that
a number is never reused or shown as if other code or other solvers had computed it.
"""

from __future__ import annotations

import functools
import hashlib
from importlib import metadata
from pathlib import Path

#: The packages whose versions can change a computed number.
NUMERICAL_STACK = ("numpy", "scipy", "cvxpy", "clarabel", "casadi", "control")


def package_versions(packages: tuple[str, ...] = NUMERICAL_STACK) -> dict[str, str | None]:
    """Installed version of each package (``None`` when it is not installed)."""
    out: dict[str, str | None] = {}
    for pkg in packages:
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = None
    return out


@functools.cache
def code_fingerprint() -> str:
    """First 16 hex digits of the SHA-256 of every ``trajopt/**/*.py`` file (path and content)
    and of the versions of :data:`NUMERICAL_STACK`: a solver upgrade changes results too.

    Studies put it in every run's spec, so a stored result of other library code is recomputed;
    a sweep records it with every result and warns when it resumes over results of other code;
    the benchmark's ``bench.json`` is reused by the report only with the same fingerprint.
    """
    root = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for f in sorted(root.rglob("*.py")):
        h.update(str(f.relative_to(root)).encode())
        h.update(f.read_bytes())
    for pkg, version in package_versions().items():
        h.update((f"{pkg}=={version}" if version else f"{pkg} missing").encode())
    return h.hexdigest()[:16]
