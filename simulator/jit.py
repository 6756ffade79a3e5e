"""Compiles the physics kernels with numba when it is installed; the same functions run as plain Python otherwise.

Numba's on-disk cache checks only the timestamp of the file a kernel is defined in, not the kernels it calls
from other files: an edit of ``vehicle.py`` would leave ``integrate.py``'s cached kernel running the old
physics. So the cache lives in a folder named by a hash of every kernel source (and numba's version): any
edit compiles afresh, and an unchanged tree reuses the cache. The folder is under ``NUMBA_CACHE_DIR`` when
that is set (the docker image's), else beside the sources, else in the system's temp folder.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

#: The files whose functions are compiled (each calls kernels of the others), and the constants they read.
KERNEL_FILES = ("actuators.py", "integrate.py", "models.py", "sensors.py", "vehicle.py", "jit.py")


def cache_dir(version: str, here: Path | None = None) -> Path:
    """The cache folder of the kernel sources in ``here`` (this package) under numba ``version``."""
    here = here or Path(__file__).resolve().parent
    h = hashlib.sha256(version.encode())
    for name in KERNEL_FILES:
        h.update((here / name).read_bytes())
    key = f"numba-{h.hexdigest()[:16]}"
    base = os.environ.get("VTAV_NUMBA_BASE") or os.environ.get("NUMBA_CACHE_DIR")
    if base:
        return Path(base) / key
    local = here / "__pycache__"
    if os.access(here, os.W_OK) and (not local.exists() or os.access(local, os.W_OK)):
        return local / key
    return Path(tempfile.gettempdir()) / f"vtav-numba-{os.getuid()}" / key


try:  # pragma: no cover - exercised by whichever path is installed
    if os.environ.get("VTAV_NO_JIT"):
        raise ImportError
    import numba

    _dir = cache_dir(numba.__version__)
    os.environ.setdefault("VTAV_NUMBA_BASE", str(_dir.parent))  # child processes: the same base, not nested
    os.environ["NUMBA_CACHE_DIR"] = str(_dir)
    numba.config.CACHE_DIR = str(_dir)

    def njit(fn):
        return numba.njit(cache=True, nogil=True)(fn)

    JIT = True
except ImportError:  # pragma: no cover

    def njit(fn):
        return fn

    JIT = False
