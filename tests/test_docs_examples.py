"""The README's and the docs' examples, executed (Sybil; conventions in tests/docs_examples.py).

One test per page: its examples run in page order, later ones build on earlier ones, and every
failure of the page is reported with its file:line, the command or example, and expected
against got. Pages whose examples take 8 s or more on 2 cores are behind the ``extended``
marker (``pytest -m extended tests/test_docs_examples.py`` runs them; see ``FAST``).
"""

import textwrap

import pytest
from docs_examples import (
    REPO,
    Page,
    append_small,
    fresh_machine_rest,
    has_examples,
    numbers_as_wildcards,
    pages,
    parse_console,
    report,
)

# Pages whose examples take under 8 s in all run in the default suite; every other page with
# examples is behind the extended marker, so that a new page's examples cannot lengthen the
# default suite unnoticed. fmomr_jax 0.1.0, 2-core x86_64 CPU VM, from an empty compilation
# cache (`pytest tests/test_docs_examples.py -m "extended or not extended" -rA` prints each
# example's time): architecture.md 1.8 s, api/index.md 1.8 s, testing.md 0.1 s; the other pages
# with examples 3.3 s (index.md, after the README warmed the cache) to 116 s (README.md).
FAST = {"docs/api/index.md", "docs/architecture.md", "docs/testing.md"}


def _page_param(path):
    name = path.relative_to(REPO).as_posix()
    slow = name not in FAST and has_examples(path)
    return pytest.param(path, id=name, marks=[pytest.mark.extended] if slow else [])


@pytest.mark.parametrize("path", [_page_param(p) for p in pages()])
def test_page_examples(path, tmp_path):
    page = Page(path, tmp_path)
    outcomes = page.run()
    print(report(outcomes, page.name))
    failures = page.failures()
    if failures:
        pytest.fail(f"{len(failures)} of {len(outcomes)} examples of {page.name} failed:\n\n"
                    + "\n\n".join(failures), pytrace=False)


def test_the_pages_are_collected():
    names = [p.relative_to(REPO).as_posix() for p in pages()]
    assert "README.md" in names and "CHANGELOG.md" not in names
    assert any(name.startswith("docs/") for name in names)


def test_every_fence_names_its_language():
    """A fence without a language is neither run nor shown as what it is: a command and its
    output is ```console, sample output ```text, a snippet that is not run ```bash."""
    import re

    fence = re.compile(r"^(?P<indent>[ \t]*)(?P<fence>`{3,}|~{3,})(?P<info>.*)$")
    bare = []
    for path in pages():
        open_fence = None
        for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            m = fence.match(line)
            if not m:
                continue
            if open_fence is None:
                open_fence = m.group("fence")
                if not m.group("info").strip():
                    bare.append(f"{path.relative_to(REPO).as_posix()}:{number}")
            elif m.group("fence")[0] == open_fence[0] and len(m.group("fence")) >= len(open_fence) \
                    and not m.group("info").strip():
                open_fence = None
    assert not bare, "fences without a language (console, pycon, python, text, bash, toml ...): " + ", ".join(bare)


# --- the collector on pages of its own --------------------------------------------------------

def _write(tmp_path, text, name="page.md"):
    """A page at the root of a repository of its own (tmp_path/root)."""
    (tmp_path / "root").mkdir(exist_ok=True)
    path = tmp_path / "root" / name
    path.write_text(textwrap.dedent(text).lstrip("\n"), encoding="utf-8")
    return path


def _line_of(path, needle):
    return next(i for i, line in enumerate(path.read_text().splitlines(), 1) if needle in line)


def _page(path, tmp_path, **options):
    page = Page(path, tmp_path / "scratch", root=path.parent, **options)
    page.run()
    return page


def test_console_blocks_pass_and_fail_with_file_and_line(tmp_path):
    path = _write(tmp_path, """
        # A page

        ```console
        $ echo hello
        hello
        $ python -c "print('took 1.234 s,   3 runs')"
        took ... s, 3 runs
        $ true
        ```

        ```console
        $ echo one two
        one three
        ```

        ```console
        $ exit 3
        ```
        """)
    page = _page(path, tmp_path)
    statuses = [o.status for o in page.outcomes]
    assert statuses == ["passed", "failed", "failed"], report(page.outcomes, page.name)
    wrong, status = page.failures()
    assert wrong.startswith(f"page.md:{_line_of(path, 'echo one two')}: $ echo one two")
    assert "Expected:\n    one three\nGot:\n    one two" in wrong
    assert status.startswith(f"page.md:{_line_of(path, 'exit 3')}: $ exit 3") and "status 3" in status


def test_commands_run_from_a_copy_of_the_repository(tmp_path):
    """Relative paths of the docs resolve in the working directory, which is not the repository."""
    (tmp_path / "root" / "sweeps").mkdir(parents=True)
    (tmp_path / "root" / "sweeps" / "a.toml").write_text("runs = 1\n")
    path = _write(tmp_path, """
        ```console
        $ cat sweeps/a.toml
        runs = 1
        $ mkdir -p runs/x && touch runs/x/out
        $ command -v fmomr python
        .../fmomr
        .../python
        ```
        """)
    page = _page(path, tmp_path)
    assert not page.failures(), page.failures()
    assert not (tmp_path / "root" / "runs").exists()
    assert (tmp_path / "scratch" / "repo" / "runs" / "x" / "out").is_file()


def test_skip_next_skips_one_block(tmp_path):
    path = _write(tmp_path, """
        <!-- skip: next -->

        ```console
        $ sbatch job.sh
        Submitted batch job ...
        ```

        ```console
        $ echo runs
        runs
        ```
        """)
    page = _page(path, tmp_path)
    assert [o.status for o in page.outcomes] == ["skipped", "passed"], page.failures()


def test_a_skip_before_a_block_that_is_never_run_applies_to_it(tmp_path):
    """A skip before a ```bash block (shown, not run) does not skip the next console block."""
    path = _write(tmp_path, """
        <!-- skip: next -->
        ```bash
        srun -n32 dask worker --scheduler-file /shared/scheduler.json &
        ```

        ```console
        $ echo runs
        runs
        ```

        ```text
        sample output
        ```
        """)
    page = _page(path, tmp_path)
    assert [(o.kind, o.status) for o in page.outcomes] == [("console", "passed")], page.failures()


def test_small_appends_to_each_fmomr_command_of_the_next_block(tmp_path):
    path = _write(tmp_path, """
        <!-- small: --set sweep.runs=8 -->
        ```console
        $ fmomr() { echo "fmomr $*"; }; fmomr sweep s.toml --out runs/s | cat
        fmomr sweep s.toml --out runs/s --set sweep.runs=8
        ```

        ```console
        $ fmomr() { echo "fmomr $*"; }; fmomr sweep s.toml
        fmomr sweep s.toml
        ```

        <!-- small: --set sweep.runs=8 -->
        ```console
        $ echo no command here
        no command here
        ```
        """)
    page = _page(path, tmp_path)
    assert [o.status for o in page.outcomes] == ["passed", "passed", "failed"], page.failures()
    assert "found no fmomr command" in page.failures()[0]


def test_under_small_a_number_matches_any_number_but_the_words_must_match(tmp_path):
    """A small block shows the full job's output: its numbers are free, its words are not."""
    path = _write(tmp_path, """
        <!-- small: --runs 8 -->
        ```console
        $ fmomr() { echo "8 runs computed in 0.4 s, 2.1e+05 run-steps/s; worst: run 3, e0 = [-0.5, 1]"; }; fmomr sweep s.toml
        10,000 runs computed in 27.7 s, 4.09e+06 run-steps/s; worst: run 9184, e0 = [1.63, -1.15]
        ```

        <!-- small: --runs 8 -->
        ```console
        $ fmomr() { echo "8 runs computed in 0.4 s; worst: y"; }; fmomr sweep s.toml
        10,000 runs computed in 27.7 s; worst: x
        ```

        ```console
        $ echo "8 runs"
        10,000 runs
        ```
        """)
    page = _page(path, tmp_path)
    assert [o.status for o in page.outcomes] == ["passed", "failed", "failed"], page.failures()
    assert "worst: x" in page.failures()[0]


def test_numbers_as_wildcards():
    assert numbers_as_wildcards("10,000 of 10,000 runs (100.0 %), 4.09e+06 run-steps/s, run 9184, "
                                "e0 = [1.63, -1.52], fig06_x.png, T_y") == \
        "... of ... runs (... %), ... run-steps/s, run ..., e0 = [..., ...], fig06_x.png, T_y"


def test_a_fresh_machine_command_runs_without_its_install():
    assert fresh_machine_rest("python3 -m venv .venv && .venv/bin/pip install -e . && "
                              ".venv/bin/fmomr sweep s.toml --out runs/s") == "fmomr sweep s.toml --out runs/s"
    assert fresh_machine_rest("python3 -m venv .venv && .venv/bin/pip install -e '.[test]' && "
                              ".venv/bin/python -m pytest -q") == "python -m pytest -q"
    assert fresh_machine_rest("fmomr sweep s.toml") == "fmomr sweep s.toml"


def test_append_small():
    args = "--set sweep.runs=8"
    assert append_small("fmomr sweep a.toml", args) == ("fmomr sweep a.toml --set sweep.runs=8", 1)
    assert append_small("fmomr sweep a.toml 2>&1 | tail -1", args) == \
        ("fmomr sweep a.toml --set sweep.runs=8 2>&1 | tail -1", 1)
    assert append_small("X=1 .venv/bin/fmomr tune t.toml && fmomr falsify f.toml > log", args) == \
        ("X=1 .venv/bin/fmomr tune t.toml --set sweep.runs=8 && fmomr falsify f.toml --set sweep.runs=8 > log", 2)
    assert append_small("echo 'fmomr | x'; python -m fmomr", args) == ("echo 'fmomr | x'; python -m fmomr", 0)


def test_parse_console():
    commands = parse_console("$ fmomr sweep a.toml \\\n    --out runs/a\nline 1\n\nline 2\n$ true\n", 10)
    assert [(c.line, c.command, c.want) for c in commands] == [
        (10, "fmomr sweep a.toml  --out runs/a", "line 1\n\nline 2\n"), (15, "true", "")]
    with pytest.raises(ValueError, match="output before any"):
        parse_console("output\n$ true\n", 1)


def test_python_and_pycon_share_one_namespace_per_page(tmp_path):
    path = _write(tmp_path, """
        ```pycon
        >>> x = 2
        >>> x * 21
        42
        >>> print("a 0.123 b")
        a ... b
        ```

        ```python
        y = x + 1
        ```

        ```pycon
        >>> y
        4
        ```

        ```python
        def f():
            raise RuntimeError("from the page")


        f()
        ```
        """)
    page = _page(path, tmp_path)
    assert [o.status for o in page.outcomes] == ["passed", "passed", "failed", "failed"]
    wrong, raised = page.failures()
    assert wrong.startswith(f"page.md:{_line_of(path, '>>> y')}: failed example:\n    y\n")
    assert "Expected:\n    4\nGot:\n    3" in wrong
    assert raised.startswith(f"page.md:{_line_of(path, 'def f')}: ```python block raised RuntimeError")
    assert f'File "page.md", line {_line_of(path, "raise RuntimeError")}' in raised


def test_a_command_that_hangs_is_killed_and_named(tmp_path):
    path = _write(tmp_path, """
        ```console
        $ sleep 30
        ```
        """)
    page = _page(path, tmp_path, timeout=1.0)
    (failure,) = page.failures()
    assert failure.startswith("page.md:2: $ sleep 30\ntimed out after 1 s")


def test_small_before_a_python_block_is_an_error(tmp_path):
    path = _write(tmp_path, """
        <!-- small: --set sweep.runs=8 -->
        ```python
        pass
        ```
        """)
    (failure,) = _page(path, tmp_path).failures()
    assert failure.startswith("page.md:1: '<!-- small: --set sweep.runs=8 -->' is followed by a python block")
    path = _write(tmp_path, """
        <!-- small: --set sweep.runs=8 -->
        ```bash
        fmomr sweep sweeps/settling_bound.toml
        ```
        """)
    (failure,) = _page(path, tmp_path).failures()
    assert "is followed by a bash (not run) block" in failure


def test_an_install_is_refused(tmp_path):
    """The working directory has no .venv of its own: an install would change the test environment."""
    path = _write(tmp_path, """
        ```console
        $ python3 -m venv .venv && .venv/bin/pip install -e .
        ```
        """)
    (failure,) = _page(path, tmp_path).failures()
    assert failure.startswith("page.md:2: $ python3 -m venv") and "installs into the environment" in failure


def test_an_error_shown_on_purpose_is_compared_with_stderr(tmp_path):
    path = _write(tmp_path, """
        ```console
        $ echo "fmomr simulate: error: m_x = 0.7 is out of range" >&2; exit 2
        fmomr simulate: error: m_x = 0.7 is out of range
        ```

        ```console
        $ echo "Traceback (most recent call last): ..." >&2; exit 1
        ...
        ```

        ```console
        $ echo "fmomr simulate: error: another message" >&2; exit 2
        fmomr simulate: error: m_x = 0.7 is out of range
        ```
        """)
    page = _page(path, tmp_path)
    assert [o.status for o in page.outcomes] == ["passed", "failed", "failed"], page.failures()
    assert all("exited with status" in failure for failure in page.failures())
