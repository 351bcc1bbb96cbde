"""Keep numba's on-disk cache honest across modules.

numba's ``cache=True`` keys a module's cached machine code on that module's own source file
only. Kernels here inline kernels from other modules (``inline="always"``), so editing
``soft_tube_gym/physics/kernels.py`` would leave, say, ``shields/kernels.py``'s cache with the
old arithmetic compiled in. :func:`invalidate_if_stale` fingerprints the sources a module
inlines and drops that module's cache files when the fingerprint changes.
"""

from __future__ import annotations

import hashlib
from pathlib import Path


def invalidate_if_stale(module_file: str, dependencies: list[str]) -> None:
    """Delete ``module_file``'s numba cache files if any of ``dependencies`` changed."""
    module = Path(module_file)
    cache_dir = module.parent / "__pycache__"
    digest = hashlib.sha256()
    for dep in dependencies:
        digest.update(Path(dep).read_bytes())
    stamp = cache_dir / f"{module.stem}.deps.sha256"
    want = digest.hexdigest()
    try:
        if stamp.read_text() == want:
            return
    except OSError:
        pass
    try:
        cache_dir.mkdir(exist_ok=True)
        for f in cache_dir.glob(f"{module.stem}.*.nb[ic]"):
            f.unlink(missing_ok=True)
        stamp.write_text(want)
    except OSError:  # a read-only install: numba falls back to its user-wide cache dir
        pass
