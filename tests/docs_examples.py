"""The README's and the docs' code blocks, executed: the collector behind tests/test_docs_examples.py.

Sybil parses each page (README.md, docs/**/*.md; CHANGELOG.md is history and is not run) into
its examples, in page order:

- a ```console block: each line that starts with ``$ `` is a command (a line ending in ``\\``
  continues on the next), run by bash (``-o pipefail``) from the page's working directory with
  the test interpreter's ``bin`` first on ``PATH``; the lines after it, up to the next ``$ ``,
  are its expected standard output, compared with doctest's ELLIPSIS and NORMALIZE_WHITESPACE.
  A command must exit 0; one with no expected lines only has to exit 0. Standard error is not
  compared (JAX's and the progress bar's lines go there); it is shown when a command fails.
  An error shown on purpose (``fmomr simulate --set predefined_time.m_x=0.7``: one line, exit
  status 2) passes when the command exits non-zero and its expected output, more than ``...``,
  matches its standard output followed by its standard error.
- a ```pycon block: a doctest (``>>> `` and ``... `` prompts, expected output lines), same flags.
- a ```python block: executed as it is.
- ``<!-- skip: next -->`` (Sybil's own skip directive; also ``skip: start`` / ``skip: end``):
  the next block is not run. Every fence counts as a block here, also one that is never run
  (```bash, ```text, ```toml), so a skip before a ```bash block skips that block only.
- ``<!-- small: ARGS -->``: ARGS are appended to every ``fmomr`` command of the next block
  (a console block), e.g. ``<!-- small: --runs 64 -->``, and every number in that block's
  expected output matches any number: the block shows the full-size job's output, and the
  small job must print the same lines with other numbers.
- a fresh-machine command, ``python3 -m venv .venv && .venv/bin/pip install ... && REST`` (the
  README's two): the install is shown, not run, since the tests run in an installed
  environment; REST runs with its ``.venv/bin/`` prefixes dropped.

The Python blocks of a page run in one interpreter of their own (a worker process started on
the page's first Python block), so they share one namespace, in page order, and see what a user
sees: ``import fmomr_jax``'s defaults, not the test suite's JAX settings.

Each page runs in a fresh working directory: a copy of the repository's files (tracked and
untracked, less what .gitignore ignores), with ``fmomr_jax/`` a symlink to the package.
Relative paths in the docs (``sweeps/settling_bound.toml``, ``--out runs/...``) work there, and
what the commands write stays out of the repository. It has no ``.venv``: a command that
installs (``pip install``, ``python -m venv``) would change the environment the tests run in, so
the collector refuses it; such a block is marked ``<!-- skip: next -->``.
"""

from __future__ import annotations

import contextlib
import doctest
import json
import os
import re
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from unittest import SkipTest

REPO = Path(__file__).resolve().parents[1]
FLAGS = doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE
# Seconds one command or one Python block may run before it is killed and reported.
TIMEOUT_S = float(os.environ.get("FMOMR_DOCS_TIMEOUT_S", "180"))
# Paths never copied into a page's working directory (build outputs, caches, environments).
NOT_COPIED = {".git", ".venv", ".ci-venv", "__pycache__", ".pytest_cache", ".mypy_cache", ".ruff_cache",
              ".hypothesis", ".jax_cache", ".ipynb_checkpoints", "runs", "out", "build", "site"}
# A fresh-machine command: a virtual environment made and the package installed, then REST.
FRESH_MACHINE = re.compile(r"^python3 -m venv \.venv && \.venv/bin/pip install (?:-e )?\S+ && (?P<rest>.+)$")
# A number in expected output, for a block run at a small size (sign, digits with thousands
# separators, decimals, exponent).
NUMBER = re.compile(r"(?<![\w.])[-+]?\d+(?:,\d{3})*(?:\.\d+)?(?:[eE][-+]?\d+)?(?![\w])")
# Commands that would install into the environment the tests run in.
INSTALLS = re.compile(r"\bpip3?\s+install\b|-m\s+pip\s+install\b|-m\s+venv\b|\buv\s+(?:pip|sync|add)\b")
# Linked, not copied: the package itself (so ``python -c`` in the working directory imports the
# same code as ``fmomr`` does).
LINKED = ("fmomr_jax",)


def pages(root: Path = REPO) -> list[Path]:
    """The user-facing pages whose examples run: README.md and docs/**/*.md, without CHANGELOG.md."""
    found = [root / "README.md"] if (root / "README.md").is_file() else []
    found += sorted(p for p in (root / "docs").rglob("*.md") if p.name != "CHANGELOG.md")
    return found


RUN = ("console", "pycon", "python")  # the fences whose blocks run
EXECUTED = re.compile(r"^[ \t>]*(?:`{3,}|~{3,})(?:console|pycon|python)[ \t]*$|<!--+\s*(?:invisible-)?code",
                      re.MULTILINE)


def has_examples(path: Path) -> bool:
    """The page has a block that runs (a console, pycon or python fence, or a hidden code block)."""
    return bool(EXECUTED.search(path.read_text(encoding="utf-8")))


def shell_env() -> dict[str, str]:
    """The environment of the commands and of the Python worker: the test interpreter's ``bin``
    first on PATH (``fmomr``, ``python``), no progress bars, matplotlib without a display, and
    a fixed terminal width for ``--help``."""
    env = dict(os.environ)
    env["PATH"] = os.path.dirname(sys.executable) + os.pathsep + env.get("PATH", "")
    env["TQDM_DISABLE"] = "1"
    env["MPLBACKEND"] = "Agg"
    env["COLUMNS"] = "80"  # as the CLI reference (docs/hooks/site.py)
    env.pop("PYTEST_CURRENT_TEST", None)
    return env


def repo_files(root: Path) -> list[str] | None:
    """Tracked and untracked files that .gitignore does not ignore, or None without git."""
    if shutil.which("git") is None or not (root / ".git").exists():
        return None
    done = subprocess.run(["git", "-C", str(root), "ls-files", "-co", "--exclude-standard", "-z"],
                          capture_output=True, timeout=60)
    if done.returncode != 0:
        return None
    return [name for name in done.stdout.decode().split("\0") if name]


def make_workdir(dest: Path, root: Path = REPO) -> Path:
    """A copy of the repository's files at ``dest`` for one page's examples (module docstring)."""
    dest.mkdir(parents=True, exist_ok=True)
    files = repo_files(root)
    if files is None:
        def ignore(_dir, names):
            return [n for n in names if n in NOT_COPIED or n.endswith(".egg-info")]

        for entry in root.iterdir():
            if dest.resolve().is_relative_to(entry.resolve()):
                continue
            if entry.name in NOT_COPIED or entry.name in LINKED or entry.name.endswith(".egg-info"):
                continue
            if entry.is_dir():
                shutil.copytree(entry, dest / entry.name, ignore=ignore, symlinks=True)
            else:
                shutil.copy2(entry, dest / entry.name)
    else:
        for name in files:
            parts = Path(name).parts
            if parts[0] in LINKED or any(p in NOT_COPIED for p in parts):
                continue
            source = root / name
            if not source.is_file():  # deleted in the working tree
                continue
            target = dest / name
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, target)
    for name in LINKED:
        if (root / name).exists():
            (dest / name).symlink_to(root / name)
    return dest


# --- console blocks ---------------------------------------------------------------------------

@dataclass
class Command:
    """One ``$ `` command of a console block: its first line in the page, the command, the
    expected output."""
    line: int
    command: str
    want: str


def parse_console(source: str, first_line: int) -> list[Command]:
    """The commands of a console block whose first source line is line ``first_line`` of the page.

    Raises ValueError for output lines before the first command."""
    commands: list[Command] = []
    lines = source.splitlines()
    i = 0
    while i < len(lines):
        text = lines[i]
        if text.startswith("$ ") or text == "$":
            line = first_line + i
            command = text[2:]
            while command.endswith("\\") and i + 1 < len(lines):
                i += 1
                command = command[:-1] + " " + lines[i].strip()
            commands.append(Command(line, command.strip(), ""))
        elif commands:
            commands[-1].want += text + "\n"
        elif text.strip():
            raise ValueError(f"line {first_line + i}: output before any '$ ' command: {text!r}")
        i += 1
    for cmd in commands:
        cmd.want = cmd.want.rstrip("\n") + "\n" if cmd.want.strip() else ""
    return commands


def _split_shell(command: str) -> list[str]:
    """``command`` split at the shell's operators outside quotes: [words, operator, words, ...].

    A redirection's file descriptor (the ``2`` of ``2>&1``) goes with its operator."""
    pieces: list[str] = []
    current, quote, i = "", "", 0
    while i < len(command):
        c = command[i]
        if quote:
            current += c
            if c == "\\" and quote == '"' and i + 1 < len(command):
                current += command[i + 1]
                i += 1
            elif c == quote:
                quote = ""
        elif c in "'\"":
            quote = c
            current += c
        elif c == "\\" and i + 1 < len(command):
            current += command[i:i + 2]
            i += 1
        elif c in "|&;<>":
            j = i
            while j < len(command) and command[j] in "|&;<>":
                j += 1
            operator = command[i:j]
            fd = re.search(r"(?<=\s)\d+$", current) if operator[0] in "<>" else None
            if fd:
                current, operator = current[:fd.start()], fd.group(0) + operator
            pieces += [current, operator]
            current = ""
            i = j
            continue
        else:
            current += c
        i += 1
    return pieces + [current]


def fresh_machine_rest(command: str) -> str:
    """What of a fresh-machine command runs here: after its install, without ``.venv/bin/``."""
    m = FRESH_MACHINE.match(command)
    if not m:
        return command
    return re.sub(r"(?<![\w/])\.venv/bin/", "", m.group("rest"))


def numbers_as_wildcards(want: str) -> str:
    """``want`` with each number replaced by ``...``: the output of a job run at a small size."""
    return NUMBER.sub("...", want)


def append_small(command: str, args: str) -> tuple[str, int]:
    """``command`` with ``args`` appended to each ``fmomr`` invocation in it (before any pipe,
    list operator or redirection of that invocation), and how many invocations there were."""
    pieces = _split_shell(command)
    out, count = [], 0
    for k, piece in enumerate(pieces):
        words = piece.split()
        while words and re.match(r"^[A-Za-z_][A-Za-z0-9_]*=", words[0]):  # VAR=value before the command
            words = words[1:]
        starts_command = k == 0 or not set(pieces[k - 1]) & set("<>")  # not a redirection's file
        if k % 2 == 0 and starts_command and words and os.path.basename(words[0]) == "fmomr":
            stripped = piece.rstrip()
            out.append(stripped + " " + args + piece[len(stripped):])
            count += 1
        else:
            out.append(piece)
    return "".join(out), count


def run_command(command: str, cwd: Path, env: dict[str, str], timeout: float = TIMEOUT_S):
    """Run ``command`` with bash in ``cwd``: (exit status or None on timeout, stdout, stderr, seconds)."""
    shell = shutil.which("bash", path=env.get("PATH"))
    argv = [shell, "-o", "pipefail", "-c", command] if shell else ["/bin/sh", "-c", command]
    start = time.perf_counter()
    proc = subprocess.Popen(argv, cwd=cwd, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, start_new_session=True)
    try:
        out, err = proc.communicate(timeout=timeout)
        status: int | None = proc.returncode
    except subprocess.TimeoutExpired:
        _kill_group(proc.pid)
        out, err = proc.communicate()
        status = None
    _kill_group(proc.pid)  # what the command left running in the background
    return status, out.decode(errors="replace"), err.decode(errors="replace"), time.perf_counter() - start


def _kill_group(pid: int) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(pid, signal.SIGKILL)


def _tail(text: str, lines: int = 25) -> str:
    rows = text.rstrip().splitlines()
    cut = rows[-lines:]
    head = f"    [... {len(rows) - lines} lines before]\n" if len(rows) > lines else ""
    return head + "".join(f"    {r}\n" for r in cut)


# --- the page --------------------------------------------------------------------------------

@dataclass
class Outcome:
    """What happened to one example of a page."""
    line: int
    kind: str
    status: str  # "passed", "failed", "skipped"
    seconds: float
    message: str = ""


@dataclass
class Page:
    """One page's examples, run in order in a working directory made under ``scratch`` on the
    first example that needs one (:func:`make_workdir`)."""
    path: Path
    scratch: Path
    root: Path = REPO
    timeout: float = TIMEOUT_S
    outcomes: list[Outcome] = field(default_factory=list)
    _small: tuple[str, int] | None = None
    _worker: Any = None
    _worker_err: Any = None
    _workdir: Path | None = None
    _ran: bool = False
    _env: dict = field(default_factory=dict)

    @property
    def workdir(self) -> Path:
        if self._workdir is None:
            self._workdir = make_workdir(self.scratch / "repo", self.root)
        return self._workdir

    @property
    def name(self) -> str:
        try:
            return self.path.resolve().relative_to(self.root.resolve()).as_posix()
        except ValueError:
            return str(self.path)

    # Sybil's parsers, with this page's evaluators.
    def parsers(self) -> list:
        from sybil.parsers.markdown import CodeBlockParser, SkipParser
        from sybil.parsers.markdown.lexers import DirectiveInHTMLCommentLexer, FencedCodeBlockLexer

        small_lexer = DirectiveInHTMLCommentLexer("small", arguments=r".+?")

        def small_parser(document):
            from sybil import Region

            for lexed in small_lexer(document):
                yield Region(lexed.start, lexed.end, lexed.lexemes["arguments"].strip(), self._eval_small)

        # Every other fence (bash, text, toml, ...) is shown, not run; it is an example all the
        # same, so that a skip or small directive before it applies to it and not to a later block.
        shown_lexer = FencedCodeBlockLexer(language=r"[^\n]*", mapping={"language": "language", "source": "source"})

        def shown_parser(document):
            for region in shown_lexer(document):
                if region.lexemes["language"].strip() not in RUN:
                    region.parsed, region.evaluator = region.lexemes["source"], self._eval_shown
                    yield region

        return [CodeBlockParser("console", self._eval_console), CodeBlockParser("pycon", self._eval_pycon),
                CodeBlockParser("python", self._eval_python), shown_parser, SkipParser(), small_parser]

    def run(self) -> list[Outcome]:
        """Evaluate every example of the page, in order; a failure does not stop the page."""
        from sybil import Sybil
        from sybil.example import SybilFailure

        document = Sybil(self.parsers(), path=str(self.root)).parse(self.path)
        env = shell_env()
        self._env = env
        try:
            for example in document:
                kind = _kind(example)
                start = time.perf_counter()
                self._ran = False
                try:
                    example.evaluate()
                    skipped = not self._ran  # Sybil's skipper took it (skip: next without a reason)
                except SkipTest:  # skip with a reason
                    skipped = True
                except SybilFailure as failure:
                    self.outcomes.append(Outcome(example.line, kind, "failed", time.perf_counter() - start,
                                                 failure.result))
                    continue
                except Exception as err:  # a malformed directive, a worker that died
                    self.outcomes.append(Outcome(example.line, kind, "failed", time.perf_counter() - start,
                                                 f"{self.name}:{example.line}: {type(err).__name__}: {err}"))
                    continue
                if kind in ("skip", "shown"):
                    continue
                if skipped:
                    if self._small is not None and kind != "small":
                        self._small = None  # the skipped block's small size goes with it
                    self.outcomes.append(Outcome(example.line, kind, "skipped", 0.0))
                elif kind != "small":
                    self.outcomes.append(Outcome(example.line, kind, "passed", time.perf_counter() - start))
            if self._small is not None:
                args, line = self._small
                self.outcomes.append(Outcome(line, "small", "failed", 0.0,
                                             f"{self.name}:{line}: '<!-- small: {args} -->' has no console block after it"))
        finally:
            self.close()
        return self.outcomes

    def failures(self) -> list[str]:
        return [o.message for o in self.outcomes if o.status == "failed"]

    # Evaluators: '' when the example passed, else the failure, naming file:line.
    def _eval_small(self, example) -> str:
        self._ran = True
        if self._small is not None:
            return f"{self.name}:{example.line}: a second '<!-- small -->' before a console block"
        self._small = (example.parsed, example.line)
        return ""

    def _eval_shown(self, example) -> str:
        self._ran = True
        language = example.region.lexemes["language"].strip() or "plain"
        _, failure = self._take_small(example, f"{language} (not run)")
        return failure

    def _first_line(self, example) -> int:
        return example.line + example.parsed.line_offset + 1

    def _take_small(self, example, kind: str) -> tuple[str, str]:
        """(args, failure) of a pending small directive for a block of ``kind``."""
        if self._small is None:
            return "", ""
        args, line = self._small
        self._small = None
        if kind != "console":
            return "", f"{self.name}:{line}: '<!-- small: {args} -->' is followed by a {kind} block, not a console block"
        return args, ""

    def _eval_console(self, example) -> str:
        self._ran = True
        args, failure = self._take_small(example, "console")
        if failure:
            return failure
        try:
            commands = parse_console(example.parsed, self._first_line(example))
        except ValueError as err:
            return f"{self.name}:{err}"
        if not commands:
            return f"{self.name}:{example.line}: a console block without a '$ ' command"
        smalled = 0
        for cmd in commands:
            command = fresh_machine_rest(cmd.command)
            want = cmd.want
            if args:
                command, n = append_small(command, args)
                smalled += n
                want = numbers_as_wildcards(want) if n else want
            where = f"{self.name}:{cmd.line}: $ {command}"
            if INSTALLS.search(command):
                return (f"{where}\ninstalls into the environment the tests run in: put '<!-- skip: next -->' "
                        "before the block, or move the install to a block of its own that is skipped")
            status, out, stderr, _ = run_command(command, self.workdir, self._env, self.timeout)
            if status is None:
                return f"{where}\ntimed out after {self.timeout:.0f} s (FMOMR_DOCS_TIMEOUT_S)\nstderr:\n{_tail(stderr)}"
            checker = _checker()
            if status != 0:
                # An error shown on purpose: the expected output is the command's stdout and stderr.
                shown = want.strip().strip(".").strip()
                if not (shown and checker.check_output(want, out + stderr, FLAGS)):
                    return f"{where}\nexited with status {status}\nstdout:\n{_tail(out)}stderr:\n{_tail(stderr)}"
            elif want and not checker.check_output(want, out, FLAGS):
                diff = checker.output_difference(doctest.Example(command, want), out, FLAGS)
                return f"{where}\n{diff}stderr:\n{_tail(stderr, 10)}"
        if args and not smalled:
            return f"{self.name}:{example.line}: '<!-- small: {args} -->' found no fmomr command in the block"
        return ""

    def _eval_pycon(self, example) -> str:
        return self._python(example, "pycon")

    def _eval_python(self, example) -> str:
        return self._python(example, "python")

    def _python(self, example, kind: str) -> str:
        self._ran = True
        _, failure = self._take_small(example, kind)
        if failure:
            return failure
        request = {"kind": kind, "source": str(example.parsed), "path": self.name, "line": self._first_line(example)}
        return self._ask_worker(request, example.line)

    # The Python worker: one interpreter per page, its namespace kept between blocks.
    def _ask_worker(self, request: dict, line: int) -> str:
        if self._worker is None:
            self._worker_err = tempfile.TemporaryFile()
            self._worker = subprocess.Popen(
                [sys.executable, "-P", str(Path(__file__).resolve()), "--worker"], cwd=self.workdir, env=self._env,
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self._worker_err, text=True,
                start_new_session=True)
        worker = self._worker
        worker.stdin.write(json.dumps(request) + "\n")
        worker.stdin.flush()
        ready, _, _ = select.select([worker.stdout], [], [], self.timeout)
        reply = worker.stdout.readline() if ready else None
        if not reply:
            why = (f"timed out after {self.timeout:.0f} s (FMOMR_DOCS_TIMEOUT_S)" if reply is None
                   else "the Python worker died")
            if reply is None:
                _kill_group(worker.pid)
            stderr = self._stderr()
            self.close()
            return f"{self.name}:{request['line']}: ```{request['kind']} block: {why}\nstderr:\n{_tail(stderr)}"
        return json.loads(reply)["failure"]

    def _stderr(self) -> str:
        if self._worker_err is None:
            return ""
        self._worker_err.seek(0)
        return self._worker_err.read().decode(errors="replace")

    def close(self) -> None:
        """Stop the page's Python worker, if it runs."""
        worker, self._worker = self._worker, None
        if worker is not None:
            try:
                worker.stdin.close()
            except OSError:  # it died
                pass
            try:
                worker.wait(timeout=30)
            except subprocess.TimeoutExpired:
                _kill_group(worker.pid)
                worker.wait()
            _kill_group(worker.pid)  # what the blocks left running (a cluster's processes)
            worker.stdout.close()
        if self._worker_err is not None:
            self._worker_err.close()
            self._worker_err = None


def _kind(example) -> str:
    evaluator = example.region.evaluator
    name = getattr(evaluator, "__name__", "")
    return {"_eval_console": "console", "_eval_pycon": "pycon", "_eval_python": "python",
            "_eval_small": "small", "_eval_shown": "shown"}.get(name, "skip")


def _checker() -> doctest.OutputChecker:
    """Sybil's doctest checker (trailing whitespace ignored, as editors strip it), else doctest's."""
    try:
        from sybil.evaluators.doctest import OutputChecker
    except ImportError:
        return doctest.OutputChecker()
    return OutputChecker()


def report(outcomes: list[Outcome], name: str) -> str:
    """One line per example: where, what, how it ended, how long it took."""
    return "\n".join(f"{name}:{o.line} {o.kind} {o.status} {o.seconds:.1f} s" for o in outcomes)


# --- the worker ------------------------------------------------------------------------------

class _Runner(doctest.DocTestRunner):
    """doctest's runner, its failure headers as ``page:line``."""

    page = ""
    first_line = 0

    def _failure_header(self, test, example):  # type: ignore[override]
        source = "".join(f"    {row}\n" for row in example.source.rstrip("\n").splitlines())
        return f"{self.page}:{self.first_line + example.lineno}: failed example:\n{source}"


def _run_python(request: dict, namespace: dict) -> str:
    import io

    path, line, source = request["path"], request["line"], request["source"]
    if request["kind"] == "pycon":
        runner = _Runner(checker=_checker(), optionflags=FLAGS | doctest.FAIL_FAST)
        runner.page, runner.first_line = path, line
        examples = doctest.DocTestParser().get_examples(source, path)
        test = doctest.DocTest(examples, namespace, path, path, line - 1, None)
        test.globs = namespace  # shared between blocks, not copied
        out: list[str] = []
        runner.run(test, out=out.append, clear_globs=False)
        return "".join(out)
    printed = io.StringIO()
    code = compile("\n" * (line - 1) + source, path, "exec")
    try:
        with contextlib.redirect_stdout(printed):
            exec(code, namespace)
    except BaseException as err:  # noqa: B036 - SystemExit from a block is a failure too
        frames = traceback.format_exception(type(err), err, err.__traceback__.tb_next if err.__traceback__ else None)
        return (f"{path}:{line}: ```python block raised {type(err).__name__}:\n" + "".join(frames)
                + ("output:\n" + _tail(printed.getvalue()) if printed.getvalue() else ""))
    return ""


def worker_main() -> None:
    """Read requests (JSON lines) on stdin, run each in one namespace, reply on the original stdout.

    What the blocks print to the process's stdout goes to stderr, so the replies stay readable."""
    replies = os.fdopen(os.dup(1), "w")
    os.dup2(2, 1)
    sys.path.insert(0, "")  # the working directory, as in an interactive interpreter
    namespace: dict = {"__name__": "__main__"}
    for line in sys.stdin:
        request = json.loads(line)
        try:
            failure = _run_python(request, namespace)
        except BaseException:  # noqa: B036 - report, keep serving
            failure = f"{request['path']}:{request['line']}: the collector failed:\n{traceback.format_exc()}"
        replies.write(json.dumps({"failure": failure}) + "\n")
        replies.flush()


if __name__ == "__main__" and sys.argv[1:] == ["--worker"]:
    worker_main()
