"""kgdata's compiled (numba) kernels: where their on-disk cache lives and how long this process
spent compiling them.

Every kernel is ``numba.njit(cache=True)``: compiled once per install and machine, then loaded
from the cache by every later process. numba's own default is a ``__pycache__`` beside the
source, else a per-user folder; neither exists for a read-only site-packages run by a user
without a writable home (a cluster worker in a container), where numba refuses to cache at
all. So, unless ``NUMBA_CACHE_DIR`` is set (then it is numba's and the user's), kgdata sets it,
before numba is imported (``kgdata/__init__.py`` calls :func:`configure_cache`), to the first
writable of ``$XDG_CACHE_HOME/kgdata/numba`` (``~/.cache/kgdata/numba``) and
``<temp>/kgdata-<uid>/numba``. Workers of one machine share it; point ``NUMBA_CACHE_DIR`` at a
shared file system to share it across a cluster. ``bash .ci/setup`` fills it
(``python -m kgdata.grasp.warm`` and ``python -m kgdata.render.warm``).

:func:`compile_seconds` counts the seconds spent compiling (cache misses only, nested
compilations once); :func:`kgdata.batch.units.run_unit` reports them per unit and the stage
reports sum them (``compile_seconds``).
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

#: The variable numba reads its cache folder from.
CACHE_VARIABLE = "NUMBA_CACHE_DIR"

_clock = {"depth": 0, "start": 0.0, "seconds": 0.0, "listening": False}


def cache_candidates() -> list[Path]:
    """The folders kgdata tries for numba's cache, in order."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    uid = os.getuid() if hasattr(os, "getuid") else "user"
    return [Path(base) / "kgdata" / "numba",
            Path(tempfile.gettempdir()) / f"kgdata-{uid}" / "numba"]


def _writable(folder: Path) -> bool:
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return False
    return os.access(folder, os.W_OK | os.X_OK)


def configure_cache() -> str | None:
    """Set ``NUMBA_CACHE_DIR`` to the first writable of :func:`cache_candidates` unless it is
    set; returns the folder numba caches in (``None``: none writable, numba's own default).

    Called before numba is imported; if it already is, its config is set too."""
    folder = os.environ.get(CACHE_VARIABLE)
    if not folder:
        folder = next((str(f) for f in cache_candidates() if _writable(f)), None)
        if folder is None:
            return None
        os.environ[CACHE_VARIABLE] = folder
    numba = sys.modules.get("numba")
    if numba is not None and not numba.config.CACHE_DIR:
        numba.config.CACHE_DIR = folder
    return folder


def listen() -> None:
    """Count compilations from now on (once per process; each module of kgdata's kernels calls
    it on import, so a kernel imported after a unit's clock started is counted too)."""
    if _clock["listening"]:
        return
    from numba.core import event

    class CompileClock(event.Listener):
        def on_start(self, _event):
            if _clock["depth"] == 0:
                _clock["start"] = time.perf_counter()
            _clock["depth"] += 1

        def on_end(self, _event):
            _clock["depth"] -= 1
            if _clock["depth"] == 0:
                _clock["seconds"] += time.perf_counter() - _clock["start"]

    event.register("numba:compile", CompileClock())
    _clock["listening"] = True


def compile_seconds() -> float:
    """Seconds this process has spent compiling numba kernels (cache misses; a cache hit costs
    nothing here), counted from the first call made after numba was imported or a module of
    kgdata's kernels was (:func:`listen`); 0.0 before (numba is not imported for it: a stage
    without kernels does not pay for numba)."""
    if not _clock["listening"]:
        if "numba" not in sys.modules:
            return 0.0
        listen()
    return _clock["seconds"]


def warm_up(what: str, warm: Callable[[], float]) -> None:
    """The ``python -m kgdata.<stage>.warm`` entry points: set the cache folder, run ``warm``
    (which returns the seconds it spent compiling) and say what it cost on stderr."""
    clock = time.perf_counter()
    folder = configure_cache()
    seconds = warm()
    print(f"{what} ready in {folder or 'numba default cache'}: {seconds:.1f} s compiling, "
          f"{time.perf_counter() - clock:.1f} s in all", file=sys.stderr)
