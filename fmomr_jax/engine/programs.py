"""The compiled programs a process keeps alive, and the memory mappings they hold.

Every compiled XLA:CPU program holds memory mappings while it is alive: about 17 for a tiny
``jax.jit`` function, hundreds for the closed loop. Linux caps the mappings of a process
(``/proc/sys/vm/max_map_count``, 65,530 by default). A process that keeps compiling new
programs and never frees any (JAX's jit caches and this package's stores keep every one alive)
reaches the cap, the next ``mmap`` fails, and XLA does not survive it: a segmentation fault, first
seen in ``executable.serialize()`` when JAX writes the program to its persistent compilation
cache (docs/upstream/xla-cpu-map-count.md has the reproducer).

This module keeps the count bounded:

- :class:`ProgramStore`: the package's stores of compiled programs (the sweep's blocks, the
  falsifier's batches) are bounded, least recently used first out, and safe to share between
  threads (a program another thread is compiling is waited for, not compiled twice);
- :func:`ensure_headroom`: before a store compiles a new program, and where a job starts, a
  process using more than :data:`HEADROOM_FRACTION` of its cap frees every compiled program
  (:func:`release`: the stores and JAX's own caches), with one warning. What is freed is
  compiled again when next used (from the persistent cache, when it is on);
- :func:`release`: the same on demand (``fmomr_jax.release_compiled()``), for a long notebook
  session that calls ``jax.jit`` functions of its own with ever new shapes.
"""

from __future__ import annotations

import gc
import os
import threading
import warnings
from collections import OrderedDict
from concurrent.futures import Future
from typing import Any, Callable

# Free the compiled programs when the process holds more than this share of its mapping cap:
# far enough from the cap that the largest program compiled next (a few thousand mappings) fits.
HEADROOM_FRACTION = 0.75
# Programs each store keeps: every static configuration of a job at once, with room to spare.
STORE_SIZE = 64

_stores: list[ProgramStore] = []
_warned = False


class ProgramStore:
    """A bounded, least-recently-used store of compiled programs, keyed by static configuration.

    ``get(key, compile)`` hands back the program stored under ``key``, or calls ``compile()``
    (after :func:`ensure_headroom`) and stores what it returns, dropping the least recently
    used program past ``size``. :func:`release` empties every store.

    Threads may share a store: while one thread compiles the program of a key, another asking
    for the same key waits for it (:func:`fmomr_jax.experiments.sweep.precompile` compiles a
    program ahead in a background thread, and the loop that runs it finds it there). If that
    compilation fails, the waiting thread compiles the program itself, and meets its own error.
    """

    def __init__(self, name: str, size: int = STORE_SIZE):
        if size < 1:
            raise ValueError(f"ProgramStore size = {size} is out of range: allowed an integer >= 1")
        self.name = name
        self.size = size
        self._programs: OrderedDict[Any, Any] = OrderedDict()
        self._compiling: dict[Any, Future] = {}
        self._lock = threading.Lock()
        _stores.append(self)

    def __contains__(self, key) -> bool:
        return key in self._programs

    def __len__(self) -> int:
        return len(self._programs)

    def get(self, key, compile: Callable[[], Any]):
        while True:
            with self._lock:
                if key in self._programs:
                    self._programs.move_to_end(key)
                    return self._programs[key]
                pending = self._compiling.get(key)
                if pending is None:
                    pending = self._compiling[key] = Future()
                    break
            try:  # another thread compiles it: wait for that
                return pending.result()
            except Exception:  # noqa: BLE001 - its compilation failed: compile here (and raise here)
                continue
        try:
            ensure_headroom()
            program = compile()
        except BaseException as err:
            with self._lock:
                del self._compiling[key]
            pending.set_exception(err)
            raise
        with self._lock:
            del self._compiling[key]
            self._programs[key] = program
            while len(self._programs) > self.size:
                self._programs.popitem(last=False)
        pending.set_result(program)
        return program

    def clear(self) -> None:
        with self._lock:
            self._programs.clear()


def mappings() -> tuple[int, int] | None:
    """(memory mappings this process holds, the kernel's cap on them), or None off Linux."""
    try:
        with open("/proc/sys/vm/max_map_count") as f:
            cap = int(f.read())
        with open(f"/proc/{os.getpid()}/maps", "rb") as f:
            used = sum(1 for _ in f)
    except (OSError, ValueError):
        return None
    return used, cap


def release() -> None:
    """Free every compiled program this process holds: the package's stores and JAX's caches
    (``jax.clear_caches()``). Nothing is lost but time: what is used again is compiled again, or
    read from the persistent compilation cache. Call it between jobs, never inside a traced function."""
    import jax

    for store in _stores:
        store.clear()
    jax.clear_caches()
    gc.collect()


def ensure_headroom(fraction: float = HEADROOM_FRACTION) -> bool:
    """Release the compiled programs if this process holds more than ``fraction`` of its cap on
    memory mappings. Returns whether it released them. Warns the first time."""
    global _warned
    use = mappings()
    if use is None or use[0] <= fraction * use[1]:
        return False
    if not _warned:
        _warned = True
        warnings.warn(f"fmomr_jax: this process holds {use[0]:,} memory mappings of the {use[1]:,} the kernel allows "
                      f"(vm.max_map_count), most of them compiled programs: freeing them (they are compiled again "
                      f"when used). See fmomr_jax.engine.programs.", stacklevel=2)
    release()
    return True
