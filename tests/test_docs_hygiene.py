"""User-facing text says what the code does now and points only inside the repository.

User-facing text is the pages (README.md, docs/**/*.md; CHANGELOG.md, the history, is not), the
docstrings of fmomr_jax (every string statement of its modules: module, class, function and
attribute docstrings, as the API reference shows them) and the command line's help
(``fmomr COMMAND --help``, which the CLI reference shows). In it, a test fails on:

- a commit hash of this repository: a token of 7 to 40 lowercase hex digits with a digit and a
  letter in it, confirmed as a commit by ``git cat-file``. Where git cannot tell (no git, no
  .git, or a shallow clone that lacks old commits) every such token counts, since in prose it is
  nearly always a hash; a token that is not one goes into ``NOT_HASHES``.
- an issue or pull-request reference: "issue 12", "issues 12", "PR 7", "(#29)".
- a file outside the repository: MODEL.md, ``../shared``, ``shared/``, absolute ``/work/`` and
  ``/tmp/`` paths.
- in a page, a relative link (``[text](path)``, ``![alt](path)``, ``[ref]: path``, an HTML
  ``href``/``src``) to a file that does not exist in the repository, or to a heading that the
  linked page does not have; anywhere, a repository path (one that starts with a top-level
  directory of the repository: ``sweeps/settling_bound.toml``, ``docs/model.md``,
  ``fmomr_jax/config.py``, ``tests/test_*.py``) that matches no file.

Each failure names file:line and the offending text.
"""

from __future__ import annotations

import ast
import re
import shutil
import subprocess
import textwrap
import unicodedata
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import pytest
from docs_examples import NOT_COPIED, REPO, pages, repo_files

# Hex tokens that are not commit hashes, for where git cannot tell (see the module docstring).
NOT_HASHES: set[str] = set()

HEX = re.compile(r"(?<![\w-])[0-9a-f]{7,40}(?![\w-])")
ISSUE_REFERENCES = [
    re.compile(r"\b(?:issues?|pull[ -]requests?)\s+#?\d+\b", re.IGNORECASE),
    re.compile(r"\bPRs?\s+#?\d+\b"),
    re.compile(r"\(#\d+\)"),
]
OUTSIDE_FILES = [
    re.compile(r"\bMODEL\.md\b"),
    re.compile(r"\.\./shared\b"),
    re.compile(r"(?<![\w./-])shared/"),
    re.compile(r"(?<![\w.~-])/(?:work|tmp)/"),
]
FENCE = re.compile(r"^[ \t]*(`{3,}|~{3,})(.*)$")
INLINE_CODE = re.compile(r"(`+)(.+?)\1")
LINK = re.compile(r"!?\[(?:[^\]\\]|\\.)*\]\(\s*<?([^)\s>]+)>?(?:\s+[\"'(][^)]*)?\)")
REFERENCE = re.compile(r"^[ \t]{0,3}\[[^\]]+\]:\s*<?(\S+?)>?(?:\s|$)", re.MULTILINE)
HTML_LINK = re.compile(r"""\b(?:href|src)\s*=\s*["']([^"']+)["']""")
HEADING = re.compile(r"^(#{1,6})[ \t]+(.+?)[ \t]*#*[ \t]*$", re.MULTILINE)
HTML_ID = re.compile(r"""<a\s[^>]*\b(?:id|name)\s*=\s*["']([^"']+)["']""")


@dataclass(frozen=True)
class Text:
    """One piece of user-facing text: where it comes from and its first line there."""
    name: str  # file (repository-relative) or "fmomr COMMAND --help"
    line: int
    text: str
    markdown: bool = False
    path: Path | None = None  # the page, for its relative links

    def where(self, offset: int) -> str:
        return f"{self.name}:{self.line + self.text.count(chr(10), 0, offset)}"


@dataclass(frozen=True)
class Finding:
    where: str
    what: str
    text: str

    def __str__(self) -> str:
        return f"{self.where}: {self.what}: {self.text!r}"


# --- the sources -----------------------------------------------------------------------------

def page_texts(root: Path = REPO) -> list[Text]:
    return [Text(p.relative_to(root).as_posix(), 1, p.read_text(encoding="utf-8"), True, p) for p in pages(root)]


def docstring_texts(package: Path, root: Path = REPO) -> list[Text]:
    """Every string statement of the package's modules (docstrings of modules, classes,
    functions and attributes), with its line."""
    found = []
    for module in sorted(package.rglob("*.py")):
        name = module.relative_to(root).as_posix()
        tree = ast.parse(module.read_text(encoding="utf-8"), filename=name)
        for node in ast.walk(tree):
            if isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant) \
                    and isinstance(node.value.value, str):
                found.append(Text(name, node.value.lineno, node.value.value))
    return found


def help_texts() -> list[Text]:
    """``fmomr --help`` and each ``fmomr COMMAND --help``."""
    import argparse

    from fmomr_jax.cli.main import build_parser

    parser = build_parser()
    found = [Text("fmomr --help", 1, parser.format_help())]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for command, sub in action.choices.items():
                found.append(Text(f"fmomr {command} --help", 1, sub.format_help()))
    return found


@cache
def user_facing() -> tuple[Text, ...]:
    return tuple(page_texts() + docstring_texts(REPO / "fmomr_jax") + help_texts())


# --- the checks ------------------------------------------------------------------------------

def hash_candidates(texts) -> list[tuple[Text, int, str]]:
    """(text, offset, token) for each hex token of 7-40 digits with a digit and a letter."""
    found = []
    for t in texts:
        for m in HEX.finditer(t.text):
            token = m.group(0)
            if re.search(r"\d", token) and re.search(r"[a-f]", token) and token not in NOT_HASHES:
                found.append((t, m.start(), token))
    return found


def git_can_tell(root: Path) -> bool:
    """git answers for this repository's whole history (not a shallow clone)."""
    if shutil.which("git") is None or not (root / ".git").exists():
        return False
    done = subprocess.run(["git", "-C", str(root), "rev-parse", "--is-shallow-repository"],
                          capture_output=True, text=True, timeout=60)
    return done.returncode == 0 and done.stdout.strip() == "false"


def commits_among(tokens, root: Path) -> set[str] | None:
    """The tokens that name a commit of the repository at ``root`` (an ambiguous prefix counts),
    or None where git cannot tell."""
    tokens = sorted(set(tokens))
    if not git_can_tell(root):
        return None
    if not tokens:
        return set()
    done = subprocess.run(["git", "-C", str(root), "cat-file", "--batch-check"], capture_output=True, text=True,
                          input="".join(f"{t}^{{commit}}\n" for t in tokens), timeout=60, check=True)
    answers = done.stdout.splitlines()
    assert len(answers) == len(tokens), done.stdout
    return {t for t, a in zip(tokens, answers) if not a.endswith(" missing")}


def commit_hashes(texts, root: Path = REPO) -> list[Finding]:
    candidates = hash_candidates(texts)
    commits = commits_among([token for _, _, token in candidates], root)
    what = "a commit hash" if commits is not None else "a hex token (a commit hash? git cannot tell; NOT_HASHES)"
    return [Finding(t.where(offset), what, token) for t, offset, token in candidates
            if commits is None or token in commits]


def issue_references(texts) -> list[Finding]:
    return [Finding(t.where(m.start()), "an issue reference", m.group(0))
            for t in texts for pattern in ISSUE_REFERENCES for m in pattern.finditer(t.text)]


def outside_files(texts) -> list[Finding]:
    return [Finding(t.where(m.start()), "a file outside the repository", _around(t.text, m.start(), m.end()))
            for t in texts for pattern in OUTSIDE_FILES for m in pattern.finditer(t.text)]


def _around(text: str, start: int, end: int) -> str:
    line_start = text.rfind("\n", 0, start) + 1
    line_end = text.find("\n", end)
    line_end = line_end if line_end >= 0 else len(text)
    line = text[line_start:line_end].strip()
    return line if len(line) <= 100 else text[max(start - 40, line_start):min(end + 40, line_end)].strip()


def mask_code(text: str, inline: bool = True) -> str:
    """The page with its fenced code blocks (and its inline code, if ``inline``) blanked out,
    lines kept, so that only the prose's links are read as links."""
    out, fence = [], None
    for line in text.split("\n"):
        m = FENCE.match(line)
        if fence is None and m:
            fence = m.group(1)
            out.append(line)
        elif fence is not None:
            if m and m.group(1)[0] == fence[0] and len(m.group(1)) >= len(fence) and not m.group(2).strip():
                fence = None
            out.append(line if fence is None else " " * len(line))
        else:
            out.append(INLINE_CODE.sub(lambda c: " " * len(c.group(0)), line) if inline else line)
    return "\n".join(out)


def slugs(page: Path) -> set[str]:
    """The anchors a page's headings get, as mkdocs (Python-Markdown's toc) and GitHub make them,
    with ``{#id}`` attributes and HTML ids."""
    text = mask_code(page.read_text(encoding="utf-8"), inline=False)
    found: set[str] = set(HTML_ID.findall(text))
    seen: dict[str, int] = {}
    for m in HEADING.finditer(text):
        title = m.group(2)
        explicit = re.search(r"\{[^}]*#([\w-]+)[^}]*\}\s*$", title)
        if explicit:
            found.add(explicit.group(1))
            title = title[:explicit.start()]
        plain = re.sub(r"`([^`]*)`", r"\1", re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", title)).strip()
        plain = re.sub(r"[*_]{1,2}([^*_]+)[*_]{1,2}", r"\1", plain)
        toc = unicodedata.normalize("NFKD", plain).encode("ascii", "ignore").decode()
        toc = re.sub(r"[-\s]+", "-", re.sub(r"[^\w\s-]", "", toc).strip().lower())
        github = re.sub(r"[^\w\- ]", "", plain.lower()).replace(" ", "-")
        for slug, dup in ((toc, "_"), (github, "-")):
            n = seen.get(slug + dup, 0)
            found.add(slug if n == 0 else f"{slug}{dup}{n}")
            seen[slug + dup] = n + 1
    return found


def site_files(root: Path = REPO) -> dict[Path, Path]:
    """The files the docs site adds from outside docs/ (the notebooks, the changelog), as
    docs/ path -> repository file: docs/hooks/site.py's ``site_files()``, which imports without
    mkdocs (the test extra alone), for ``root``'s notebooks."""
    import importlib.util

    docs = root / "docs"
    spec = importlib.util.spec_from_file_location("fmomr_docs_site_hook", REPO / "docs" / "hooks" / "site.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    module.NOTEBOOKS, module.CHANGELOG = root / "notebooks", root / "CHANGELOG.md"  # a test's own tree
    return {(docs / uri).resolve(): Path(path) for uri, path in module.site_files().items()}


def top_dirs(root: Path) -> list[str]:
    """The repository's top-level directories: those of its files (tracked, or untracked and not
    ignored), or without git those that are not build outputs, caches or environments."""
    files = repo_files(root)
    if files is not None:
        return sorted({Path(f).parts[0] for f in files if len(Path(f).parts) > 1})
    return sorted(p.name for p in root.iterdir() if p.is_dir() and p.name not in NOT_COPIED
                  and not p.name.endswith(".egg-info"))


def _repo_path(match: str) -> str:
    """A path as written, less a Markdown emphasis that closes on it (``**docs/model.md**``)."""
    path = re.sub(r"(?<=[^/*])\*+$", "", match)
    return path.rstrip("]") if "[" not in path else path


def _path_exists(root: Path, path: str) -> bool:
    path = path.rstrip("/")
    if any(c in path for c in "*?["):
        try:
            return any(root.glob(path))
        except ValueError:  # not a pattern pathlib takes
            return False
    return (root / path).exists()


def missing_paths(texts, root: Path = REPO) -> list[Finding]:
    """Links of the pages that do not resolve, and repository paths that match no file."""
    findings = []
    added = site_files(root)
    dirs = "|".join(re.escape(d) for d in top_dirs(root))
    repo_path = re.compile(rf"(?<![\w./~$:-])(?:{dirs})/[\w./*?\[\]-]*[\w*\]/]")
    for t in texts:
        found: list[tuple[int, Finding]] = []
        links: list[tuple[int, int, str]] = []
        if t.markdown and t.path is not None:
            prose = mask_code(t.text)
            links = [(m.start(1), m.end(1), m.group(1)) for pattern in (LINK, REFERENCE, HTML_LINK)
                     for m in pattern.finditer(prose)]
        for m in repo_path.finditer(t.text):
            if any(start <= m.start() < end for start, end, _ in links):
                continue  # a link's target: checked as a link below
            path = _repo_path(m.group(0))
            if not _path_exists(root, path):
                found.append((m.start(), Finding(t.where(m.start()), "a repository path that matches no file", path)))
        for offset, _, target in links:
            if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.IGNORECASE) or target.startswith("//"):
                continue  # a URL
            file, _, anchor = target.partition("#")
            resolved = (t.path.parent / file).resolve() if file and t.path else t.path
            assert resolved is not None
            resolved = added.get(resolved, resolved)  # a file the site adds from outside docs/
            what = ""
            try:
                resolved.relative_to(root.resolve())
            except ValueError:
                what = "a link out of the repository"
            else:
                if not resolved.exists():
                    what = "a link to a missing file"
                elif anchor and resolved.suffix == ".md" and anchor not in slugs(resolved):
                    what = "a link to a missing heading"
            if what:
                found.append((offset, Finding(t.where(offset), what, target)))
        findings += [f for _, f in sorted(found, key=lambda pair: pair[0])]
    return findings


def _fail(findings, what):
    if findings:
        pytest.fail(f"{len(findings)} {what}:\n" + "\n".join(map(str, findings)), pytrace=False)


# --- the repository's user-facing text -------------------------------------------------------

def test_no_commit_hashes():
    _fail(commit_hashes(user_facing()), "commit hashes in user-facing text (history goes to CHANGELOG.md)")


def test_no_issue_references():
    _fail(issue_references(user_facing()), "issue references in user-facing text")


def test_no_files_outside_the_repository():
    _fail(outside_files(user_facing()), "references to files outside the repository")


def test_links_and_paths_exist():
    _fail(missing_paths(user_facing()), "links or repository paths that do not resolve")


# --- the checks on planted text --------------------------------------------------------------

def _page(tmp_path, text, name="page.md") -> Text:
    path = tmp_path / name
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(textwrap.dedent(text).lstrip("\n"), encoding="utf-8")
    return Text(path.relative_to(tmp_path).as_posix(), 1, path.read_text(), True, path)


def test_a_planted_commit_hash_fails_and_a_hex_word_passes(tmp_path):
    if not git_can_tell(REPO):
        pytest.skip("git cannot tell this repository's commits here (no git, no .git, or a shallow clone)")
    head = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short=9", "HEAD"], capture_output=True,
                          text=True, check=True).stdout.strip()
    page = _page(tmp_path, f"""
        # A page

        Measured at commit {head}, in deadbeef and 0123abcd (a hex word and a hex token that
        are not commits).
        """)
    (finding,) = commit_hashes([page])
    assert (finding.where, finding.what, finding.text) == ("page.md:3", "a commit hash", head)


def test_without_git_every_hex_token_with_a_digit_counts(tmp_path):
    page = _page(tmp_path, "deadbeef, cafe, a1b2c3d, 1234567 and run 9184\n")
    (finding,) = commit_hashes([page], root=tmp_path)
    assert (finding.where, finding.text) == ("page.md:1", "a1b2c3d") and "git cannot tell" in finding.what


def test_issue_references_and_outside_files(tmp_path):
    page = _page(tmp_path, """
        Issue 12 laid this out (#29), issues 3 and 4 and PR 7 too.
        Run 9184 is the worst; see the model (MODEL.md section 7, ../shared/x) in /work/main.
        The issued 12 items; a shared library; /usr/bin/chromium.
        """)
    assert [(f.where, f.text) for f in issue_references([page])] == [
        ("page.md:1", "Issue 12"), ("page.md:1", "issues 3"), ("page.md:1", "PR 7"), ("page.md:1", "(#29)")]
    assert [f.where for f in outside_files([page])] == ["page.md:2"] * 3


def test_links_anchors_and_repository_paths(tmp_path):
    (tmp_path / "sweeps").mkdir()
    (tmp_path / "sweeps" / "a.toml").write_text("")
    (tmp_path / "docs").mkdir()
    _page(tmp_path, "# Sweeps\n\n## Outputs and `plots`\n\n## Outputs and `plots`\n", "docs/sweeps.md")
    page = _page(tmp_path, """
        # Links

        [ok](docs/sweeps.md#outputs-and-plots), [twice](docs/sweeps.md#outputs-and-plots_1),
        [gone](docs/tuning.md), [no heading](docs/sweeps.md#results), [out](../elsewhere.md),
        [web](https://example.org/x.md), run `sweeps/a.toml` and **sweeps/a.toml**, not `sweeps/b.toml` or sweeps/c*.toml.

        ```console
        $ fmomr sweep sweeps/d.toml --out runs/d
        ```
        See [here](#missing) and `[not a link](nowhere.md)`.
        """)
    found = [(f.where, f.what.split()[-1], f.text) for f in missing_paths([page], root=tmp_path)]
    assert found == [
        ("page.md:4", "file", "docs/tuning.md"), ("page.md:4", "heading", "docs/sweeps.md#results"),
        ("page.md:4", "repository", "../elsewhere.md"),
        ("page.md:5", "file", "sweeps/b.toml"), ("page.md:5", "file", "sweeps/c*.toml"),
        ("page.md:8", "file", "sweeps/d.toml"), ("page.md:10", "heading", "#missing")]


def test_docstrings_are_read_with_their_lines(tmp_path):
    package = tmp_path / "pkg"
    package.mkdir()
    (package / "mod.py").write_text(textwrap.dedent('''
        """A module."""

        X = 1
        """The number of runs (MODEL.md section 7)."""


        def f():
            """Do it.

            As in issue 12."""
        ''').lstrip("\n"))
    texts = docstring_texts(package, root=tmp_path)
    assert [f.where for f in outside_files(texts)] == ["pkg/mod.py:4"]
    assert [f.where for f in issue_references(texts)] == ["pkg/mod.py:10"]


def test_links_to_the_files_the_site_adds(tmp_path):
    """A docs page links the notebooks and the changelog where the site puts them (docs/hooks/site.py)."""
    (tmp_path / "notebooks").mkdir()
    (tmp_path / "notebooks" / "00_explore.ipynb").write_text("{}")
    (tmp_path / "CHANGELOG.md").write_text("# Changelog\n\n## 0.1.0\n")
    page = _page(tmp_path, """
        [explore](notebooks/00_explore.ipynb), [changes](changelog.md#010), [not yet](changelog.md#020),
        [no such notebook](notebooks/99.ipynb)
        """, "docs/index.md")
    found = [(f.where, f.text) for f in missing_paths([page], root=tmp_path)]
    assert found == [("docs/index.md:1", "changelog.md#020"), ("docs/index.md:2", "notebooks/99.ipynb")]
