"""numba's on-disk cache of the solver kernels, kept consistent across their modules.

numba keys a cached function on its own source file only, while a kernel's compiled code also
contains every jitted function it calls from the other kernel modules. After an edit of one of
them the callers' caches would be stale, so the caches of all kernel modules are dropped
together whenever any of their sources changes.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

#: kernel modules whose compiled code calls into each other
KERNEL_MODULES = ("_cones", "_riccati", "_ipm")


def drop_stale_cache() -> None:
    """Remove the kernels' numba cache files when the kernels' sources changed."""
    here = Path(__file__).parent
    digest = hashlib.sha256()
    for name in KERNEL_MODULES:
        digest.update((here / f"{name}.py").read_bytes())
    cache = here / "__pycache__"
    stamp = cache / "kernels.sha256"
    try:
        if stamp.exists() and stamp.read_text() == digest.hexdigest():
            return
        for name in KERNEL_MODULES:
            for f in cache.glob(f"{name}.*.nb[ic]"):
                f.unlink(missing_ok=True)
        cache.mkdir(exist_ok=True)
        stamp.write_text(digest.hexdigest())
    except OSError:  # a read-only install: numba then caches elsewhere or not at all
        pass
