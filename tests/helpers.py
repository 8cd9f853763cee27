"""Small test helpers (diffrax-style), importable as ``from helpers import ...``."""

import copy
import os
import threading
from pathlib import Path

import jax
import numpy as np

# Child processes are read from /proc (Linux); elsewhere only threads are checked.
PROC = Path("/proc/self").is_dir()
# Threads a library keeps for the whole process by design, started on first use: distributed's
# one offload thread (a module-level pool it shuts down at exit).
PROCESS_WIDE_THREADS = ("Dask-Offload",)


def child_processes() -> dict[int, str]:
    """This process's live children (pid -> command line), from /proc; zombies are not live.

    Python's multiprocessing resource tracker is left out: one per process, started on first
    use of multiprocessing and meant to outlive every pool."""
    me = os.getpid()
    children = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
            cmdline = (stat.parent / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
        except OSError:  # gone while we looked
            continue
        state, ppid = fields[0], int(fields[1])
        if ppid == me and state != "Z" and "multiprocessing.resource_tracker" not in cmdline:
            children[int(stat.parent.name)] = cmdline
    return children


def leftovers(threads_before: set, children_before: dict) -> list[str]:
    """Threads and child processes alive now that were not alive before, in words."""
    threads = [f"thread {t.name!r}" + (" (daemon)" if t.daemon else "")
               for t in threading.enumerate() if t not in threads_before and t.is_alive()
               and not t.name.startswith(PROCESS_WIDE_THREADS)]
    children = child_processes() if PROC else {}
    processes = [f"process {pid}: {cmd[:120]}" for pid, cmd in children.items() if pid not in children_before]
    return threads + processes


def assert_close_to_scale(ours, reference, what, rtol=1e-9):
    """``ours`` equals ``reference`` to ``rtol`` relative to the reference's own scale (its
    largest finite magnitude: a component that passes through 0 has no scale of its own).
    None (a loop without a compensator has no compensator state) equals None only."""
    if ours is None or reference is None:
        assert ours is None and reference is None, f"{what}: {ours!r} against {reference!r}"
        return
    ours, reference = np.asarray(ours, float), np.asarray(reference, float)
    scale = np.nanmax(np.abs(reference)) if np.any(np.isfinite(reference)) else 1.0
    np.testing.assert_allclose(ours, reference, rtol=rtol, atol=rtol * scale, equal_nan=True, err_msg=what)


def tree_allclose(a, b, rtol=1e-12, atol=1e-12, equal_nan=True):
    leaves_a, leaves_b = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    assert len(leaves_a) == len(leaves_b)
    return all(np.allclose(np.asarray(x), np.asarray(y), rtol=rtol, atol=atol, equal_nan=equal_nan)
               for x, y in zip(leaves_a, leaves_b))


def spy_for_batch(monkeypatch) -> list:
    """The ``varying`` sets the paper's sensor is told (``GaussianNoise.for_batch``), in call order."""
    from fmomr_jax.model.sensor import GaussianNoise

    told: list = []
    for_batch = GaussianNoise.for_batch
    monkeypatch.setattr(GaussianNoise, "for_batch", lambda self, varying: told.append(varying) or for_batch(self, varying))
    return told


# A sweep small enough for a test: 24 runs over 0.2 s, narrow blocks, two varied fields.
TINY_SWEEP = {
    "preset": "nominal",
    "settings": {"t_final": 0.2},
    "sweep": {
        "runs": 24,
        "seed": 3,
        "chunk": 10,
        "block": 8,
        "vary": {
            "initial": {"pose": {"disk": 2.0, "heading": [-1.5, 1.5]}},
            "limits": {"torque": {"log_uniform": [1e2, 1e5]}},
        },
    },
}


def tiny_sweep(**sweep_changes):
    """A deep copy of :data:`TINY_SWEEP` with some ``[sweep]`` keys changed."""
    data = copy.deepcopy(TINY_SWEEP)
    data["sweep"].update(sweep_changes)
    return data


def assert_tables_identical(a, b):
    """Same columns, same rows, bitwise (NaN == NaN): two pyarrow tables."""
    assert a.column_names == b.column_names
    assert a.num_rows == b.num_rows
    for name in a.column_names:
        x = a.column(name).to_numpy(zero_copy_only=False)
        y = b.column(name).to_numpy(zero_copy_only=False)
        if x.dtype.kind == "f":
            assert np.array_equal(x.view(np.uint64), y.view(np.uint64)), name
        else:
            assert np.array_equal(x, y), name


def unchecked_replace(params, **paths):
    """``params`` with the leaves at ``paths`` (``"initial.pose"``) set without any check, as a
    pytree made by ``tree_map`` is: how a test puts a NaN start into a batch, to exercise the
    loop's per-run failure path. The door of ``fm.simulate_batch`` refuses such a concrete
    value; run it traced (``jax.jit``), as a user's jit would, or below the door."""
    import jax.numpy as jnp

    from fmomr_jax.params import leaf_path

    missing = set(paths) - {leaf_path(p) for p, _ in jax.tree_util.tree_leaves_with_path(params)}
    assert not missing, missing
    return jax.tree_util.tree_map_with_path(
        lambda p, leaf: jnp.asarray(paths[leaf_path(p)]) if leaf_path(p) in paths else leaf, params)
