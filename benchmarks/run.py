"""Run the trajopt benchmark: ``python benchmarks/run.py [--quick] [--json FILE]``.

The same as ``trajopt bench`` (see :mod:`trajopt.bench`); BLAS and OpenMP are pinned to one thread
before numpy loads.
"""

from __future__ import annotations

import os
import sys

for _key in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_key] = "1"

from trajopt.cli import main  # noqa: E402  (after the environment is set)

if __name__ == "__main__":
    raise SystemExit(main(["bench", *sys.argv[1:]]))
