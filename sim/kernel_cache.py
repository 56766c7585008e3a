"""Where numba keeps the compiled kernels: a folder keyed by the kernels' source, so a stale kernel is never loaded.

Contract. `use_source_keyed_cache()` (called by `sim/__init__` before any kernel is defined) points numba's cache
at `$XDG_CACHE_HOME/particle-lab/numba/<key>` (default `~/.cache/...`), where the key hashes the text of every
module of `sim/` and of each module of `lab/` that defines a compiled kernel (lab's kernel modules import sim
first, so the choice is made before them). numba's own cache checks only the timestamp of the
file that defines a function, not of the modules whose kernels it inlined: after an edit of `sim/collision.py`,
`sim/fast_path.py`'s cached kernel kept the old collision rule (seen: a whole chart of stale results). Any edit
of that source, and any upgrade, now compiles afresh; an unchanged tree loads from the cache (numba still checks
each file's own timestamp within it). Each key is a folder of its own: old ones can be deleted at will. A user's
NUMBA_CACHE_DIR wins; an unwritable cache home leaves numba's default.
"""

from __future__ import annotations

import hashlib
import os
import pathlib

ROOTS = ("sim", "lab")


def source_key(root: pathlib.Path) -> str:
    digest = hashlib.sha256()
    for folder in ROOTS:
        for path in sorted((root / folder).glob("*.py")):
            text = path.read_bytes()
            # All of sim/ (its enums and tuples are frozen into the kernels too), lab/'s kernel modules.
            if folder == "sim" or b"@njit" in text:
                digest.update(f"{folder}/{path.name}".encode() + b"\0" + text)
    return digest.hexdigest()[:16]


def use_source_keyed_cache() -> str | None:
    if os.environ.get("NUMBA_CACHE_DIR"):
        return None
    import numba
    home = pathlib.Path(os.environ.get("XDG_CACHE_HOME") or pathlib.Path.home() / ".cache")
    folder = home / "particle-lab" / "numba" / source_key(pathlib.Path(__file__).resolve().parent.parent)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    numba.config.CACHE_DIR = str(folder)
    return str(folder)
