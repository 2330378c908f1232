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
    """Installed version of each package (``None`` when it is not installed).

    Examples
    --------
    >>> import numpy as np
    >>> from trajopt.provenance import package_versions
    >>> v = package_versions(("numpy", "no-such-package"))
    >>> v["numpy"] == np.__version__, v["no-such-package"]
    (True, None)
    """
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

    Examples
    --------
    >>> from trajopt.provenance import code_fingerprint
    >>> fp = code_fingerprint()
    >>> len(fp), int(fp, 16) >= 0, code_fingerprint() == fp
    (16, True, True)
    """
    root = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for f in sorted(root.rglob("*.py")):
        h.update(str(f.relative_to(root)).encode())
        h.update(f.read_bytes())
    for pkg, version in package_versions().items():
        h.update((f"{pkg}=={version}" if version else f"{pkg} missing").encode())
    return h.hexdigest()[:16]


#: Environment that runs BLAS / OpenMP on one thread. The MPC programs are small (matrices of a
#: few hundred rows), where BLAS threads only add overhead and noise to the timings.
SINGLE_THREAD_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}

#: Whether :func:`pin_blas_threads` ran before numpy was loaded (``None``: it never ran).
_PINNED: bool | None = None


def pin_blas_threads() -> bool:
    """Default BLAS / OpenMP to one thread (:data:`SINGLE_THREAD_ENV`) for this process.

    Variables already set in the environment win. The setting takes effect only when numpy is
    not loaded yet (BLAS reads it once); returns whether it did. The command line calls it on
    import, so that every timing it prints or writes is measured the same way.

    Examples
    --------
    In a fresh process it takes effect, and a value set beforehand wins (shown in a
    subprocess, since the call changes the environment of the process it runs in):

    >>> import os, subprocess, sys
    >>> code = "import trajopt.provenance as p; print(p.pin_blas_threads(), p.blas_threads())"
    >>> env = {**os.environ, "OPENBLAS_NUM_THREADS": "3"}
    >>> subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True).stdout
    'True 3\\n'
    """
    import os
    import sys

    global _PINNED
    for key, value in SINGLE_THREAD_ENV.items():
        os.environ.setdefault(key, value)
    _PINNED = "numpy" not in sys.modules
    return _PINNED


def blas_threads() -> str:
    """How BLAS threads were set for the timings of this process (for title pages and JSON).

    Examples
    --------
    With neither ``OPENBLAS_NUM_THREADS`` nor ``OMP_NUM_THREADS`` set, BLAS picks its own count:

    >>> import os, subprocess, sys
    >>> unset = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")
    >>> env = {k: v for k, v in os.environ.items() if k not in unset}
    >>> code = "import trajopt.provenance as p; print(p.blas_threads())"
    >>> subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True).stdout
    'library default (all cores)\\n'
    """
    import os

    value = os.environ.get("OPENBLAS_NUM_THREADS") or os.environ.get("OMP_NUM_THREADS")
    if value is None:
        return "library default (all cores)"
    if _PINNED is False:
        return f"{value} requested after numpy loaded (may not apply)"
    return value


__all__ = [
    "NUMERICAL_STACK",
    "SINGLE_THREAD_ENV",
    "blas_threads",
    "code_fingerprint",
    "package_versions",
    "pin_blas_threads",
]
