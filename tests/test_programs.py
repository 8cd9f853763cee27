"""The compiled programs a process keeps (fmomr_jax/engine/programs.py): bounded stores, and
freeing them gives the kernel's memory mappings back before the process reaches its cap."""

import threading
import warnings

import jax
import jax.numpy as jnp
import pytest
from helpers import leftovers

import fmomr_jax as fm
from fmomr_jax.engine import programs


def test_a_store_compiles_each_key_once_and_drops_the_least_recently_used():
    store = programs.ProgramStore("test", size=2)
    compiled = []

    def compile_(key):
        compiled.append(key)
        return f"program {key}"

    assert store.get("a", lambda: compile_("a")) == "program a"
    assert store.get("a", lambda: compile_("a")) == "program a"
    store.get("b", lambda: compile_("b"))
    store.get("a", lambda: compile_("a"))  # a is now the most recent
    store.get("c", lambda: compile_("c"))  # b goes
    assert compiled == ["a", "b", "c"]
    assert "a" in store and "c" in store and "b" not in store and len(store) == 2
    fm.release_compiled()
    assert len(store) == 0
    with pytest.raises(ValueError, match="size = 0 is out of range"):
        programs.ProgramStore("test", size=0)


def test_threads_asking_for_one_key_share_one_compilation():
    """A program another thread is compiling is waited for, not compiled a second time."""
    store = programs.ProgramStore("test")
    started, release = threading.Event(), threading.Event()
    calls = []

    def slow():
        calls.append("slow")
        started.set()
        assert release.wait(10)
        return "program"

    got = {}
    first = threading.Thread(target=lambda: got.setdefault("first", store.get("k", slow)))
    first.start()
    assert started.wait(10)
    second = threading.Thread(target=lambda: got.setdefault("second", store.get("k", lambda: calls.append("again"))))
    second.start()
    second.join(0.2)
    assert second.is_alive()  # waiting for the first thread's compilation
    release.set()
    first.join(10)
    second.join(10)
    assert got == {"first": "program", "second": "program"} and calls == ["slow"]


def test_a_failed_compilation_leaves_the_waiting_thread_to_compile_and_meet_its_own_error():
    store = programs.ProgramStore("test")
    started, release = threading.Event(), threading.Event()

    def failing():
        started.set()
        assert release.wait(10)
        raise RuntimeError("the first thread's error")

    errors = {}

    def ask(name, compile_):
        try:
            store.get("k", compile_)
        except RuntimeError as err:
            errors[name] = str(err)

    first = threading.Thread(target=ask, args=("first", failing))
    first.start()
    assert started.wait(10)
    second = threading.Thread(target=ask, args=("second", lambda: (_ for _ in ()).throw(RuntimeError("its own"))))
    second.start()
    release.set()
    first.join(10)
    second.join(10)
    assert errors == {"first": "the first thread's error", "second": "its own"}
    assert "k" not in store and store.get("k", lambda: "program") == "program"  # nothing left pending


def test_headroom_releases_above_the_fraction_only_and_warns_once(monkeypatch):
    store = programs.ProgramStore("test")
    store.get("k", lambda: "program")
    monkeypatch.setattr(programs, "_warned", False)
    monkeypatch.setattr(programs, "mappings", lambda: (700, 1000))
    assert not programs.ensure_headroom(0.75) and len(store) == 1
    monkeypatch.setattr(programs, "mappings", lambda: (751, 1000))
    with pytest.warns(UserWarning, match="751 memory mappings of the 1,000 the kernel allows"):
        assert programs.ensure_headroom(0.75)
    assert len(store) == 0
    store.get("k", lambda: "program")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the second time it releases without a word
        assert programs.ensure_headroom(0.75)
    assert len(store) == 0
    monkeypatch.setattr(programs, "mappings", lambda: None)  # not Linux: nothing to measure, nothing done
    assert not programs.ensure_headroom(0.0)


@pytest.mark.skipif(programs.mappings() is None, reason="memory mappings are read from /proc (Linux)")
def test_compiled_programs_hold_mappings_and_releasing_them_gives_the_mappings_back(monkeypatch):
    fm.release_compiled()
    before = programs.mappings()[0]
    fns = []
    for n in range(1, 41):  # 40 programs: a new shape each
        f = jax.jit(lambda x: jnp.sin(x) + jnp.cumsum(x))
        f(jnp.ones(n)).block_until_ready()
        fns.append(f)
    held = programs.mappings()[0] - before
    assert held > 40 * 5, held  # about 17 each on XLA:CPU
    assert sum(f._cache_size() for f in fns) == 40
    # Above a threshold set just under the current use, the headroom check frees them.
    used, cap = programs.mappings()
    monkeypatch.setattr(programs, "_warned", False)
    with pytest.warns(UserWarning, match="freeing them"):
        assert programs.ensure_headroom((used - 1) / cap)
    assert sum(f._cache_size() for f in fns) == 0
    assert programs.mappings()[0] - before < held / 2, (held, programs.mappings()[0] - before)


def test_the_suites_leftover_check_sees_a_thread_that_outlives_its_module():
    before = set(threading.enumerate())
    stop = threading.Event()
    thread = threading.Thread(target=stop.wait, name="left-running", daemon=True)
    thread.start()
    try:
        assert leftovers(before, {}) == ["thread 'left-running' (daemon)"]
    finally:
        stop.set()
        thread.join()
    assert leftovers(before, {}) == []
