"""Room for PoCL's kernel cache, checked before PoCL loads.

PoCL writes every program it builds to its kernel cache (``POCL_CACHE_DIR``, else
``$XDG_CACHE_HOME/pocl/kcache``, else ``~/.cache/pocl/kcache``). On a full disk its LLVM ends
the process with ``LLVM ERROR: IO failure on output stream`` and no message of ours (issue 18
item 9). PoCL reads ``POCL_CACHE_DIR`` when it loads (the first ``cl.get_platforms()``), so
``ensure_room`` runs before that (``devices.list_devices``): when the cache's file system has
less than ``MIN_FREE_BYTES`` free for us (or cannot be written), the cache moves to a folder
in the system's temporary directory with a warning; when that has no room either, a
``DeviceError`` says so in one line.
"""

from __future__ import annotations

import os
import tempfile
import warnings
from pathlib import Path
from typing import Callable, MutableMapping

from ssr_cl.errors import DeviceError

MIN_FREE_BYTES = 64 * 2**20  # a few programs of ssr-cl take ~10 MB in the cache


class PoclCacheWarning(UserWarning):
    """The kernel cache was moved to a folder with room."""


def cache_dir(environ: MutableMapping[str, str] = os.environ) -> Path:
    if environ.get("POCL_CACHE_DIR"):
        return Path(environ["POCL_CACHE_DIR"])
    base = environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "pocl" / "kcache"


def usable_bytes(path: Path) -> int:
    """Bytes we could write under ``path`` (its nearest existing folder): 0 if not writable."""
    p = Path(path).absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    try:
        if not p.is_dir() or not os.access(p, os.W_OK | os.X_OK):
            return 0
        st = os.statvfs(p)
    except OSError:
        return 0
    return st.f_bavail * st.f_frsize


def fallback_dir() -> Path:
    return Path(tempfile.gettempdir()) / f"ssr-cl-pocl-cache-{os.getuid() if hasattr(os, 'getuid') else 0}"


def ensure_room(environ: MutableMapping[str, str] = os.environ,
                free: Callable[[Path], int] = usable_bytes) -> None:
    if environ.get("POCL_KERNEL_CACHE") == "0":
        return
    here = cache_dir(environ)
    room = free(here)
    if room >= MIN_FREE_BYTES:
        return
    other = fallback_dir()
    if other != here and free(other) >= MIN_FREE_BYTES:
        environ["POCL_CACHE_DIR"] = str(other)
        warnings.warn(f"PoCL's kernel cache {here} has {room / 2**20:.0f} MiB free (or cannot be written): "
                      f"using {other}", PoclCacheWarning, stacklevel=2)
        return
    raise DeviceError(f"no room for PoCL's kernel cache: {here} has {room / 2**20:.0f} MiB free and {other} "
                      f"{free(other) / 2**20:.0f} MiB (at least {MIN_FREE_BYTES // 2**20} MiB needed); "
                      "free some space or set POCL_CACHE_DIR")
