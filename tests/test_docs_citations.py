"""Comments, docstrings and docs cite only what is in the repository.

- No "reference.md" (a digest kept outside the repository), no ``paper.tex`` or shared-folder
  path, no ticket number ("issue 7", "issues/7"): the physics and its sources are in
  ``docs/``, and a comment states the reason itself. Upstream library bugs we work around are
  named, with their project and number, in ``docs/dependencies.md`` only, written
  ``owner/project issue N``.
- Every ``docs/...`` path cited exists, and a section cited after it (``docs/physics.md,
  "Torque law"``) is one of that page's headings (or the start of one) or a bold lead in it.

The root README.md is left out: it is rewritten separately and is not a comment.
"""

from __future__ import annotations

import io
import re
import tokenize
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCANNED_DIRS = (
    "windfarm_apc",
    "services",
    "tests",
    "benchmarks",
    "scripts",
    "scenarios",
    "deploy",
    "docs",
)
TOP_LEVEL_FILES = ("pyproject.toml", "Makefile")
SUFFIXES = {".py", ".md", ".yml", ".yaml", ".toml", ".sh", ".cfg", ".ini", ".txt"}
SKIPPED_PARTS = {"__pycache__", ".venv", ".git", "results", "node_modules"}
THIS_FILE = Path(__file__).resolve()

OUTSIDE_REFERENCES = re.compile(
    r"reference\.md|paper\.tex|shared/(?:seed|docs)|/work/shared", re.IGNORECASE
)
TICKET = re.compile(
    r"\bissues?\s*#?\s*\d+(?:\s*/\s*\d+)*|\bissues/\d+|(?<![\w&])#\d{1,5}\b", re.IGNORECASE
)
# In docs/ an upstream issue is cited with its project: "eclipse-zenoh/zenoh-python issue 434".
UPSTREAM_ISSUE = re.compile(r"[\w.-]+/[\w.-]+\s+issues?\s+\d+", re.IGNORECASE)

DOCS_PATH = re.compile(r"docs/[\w./-]*[\w/]")
# A docs page, then (after a comma, maybe a closing backtick and comment markers) a quoted
# section name; further names may follow with "to", "and" or a comma.
SECTION_CITATION = re.compile(r"(docs/[\w./-]+\.md)`?,(?:\s|#:?)*[\"']([^\"']{1,80}?)[\"']")
FURTHER_SECTION = re.compile(r"\s*(?:,|and|to)\s*[\"']([^\"']{1,80}?)[\"']")


def _one_line(name: str) -> str:
    """A section name as written across comment lines, on one line."""
    return re.sub(r"\s+", " ", re.sub(r"\n\s*#:?", " ", name)).strip()


def _scanned_files() -> list[Path]:
    files = [ROOT / name for name in TOP_LEVEL_FILES if (ROOT / name).is_file()]
    for directory in SCANNED_DIRS:
        for path in sorted((ROOT / directory).rglob("*")):
            if not path.is_file() or SKIPPED_PARTS & set(path.relative_to(ROOT).parts):
                continue
            if path.suffix in SUFFIXES and path.resolve() != THIS_FILE:
                files.append(path)
    return files


def _python_prose(text: str) -> str:
    """The comments and string literals (docstrings among them) of a Python source."""
    kinds = {tokenize.COMMENT, tokenize.STRING, getattr(tokenize, "FSTRING_MIDDLE", None)}
    pieces = []
    try:
        for token in tokenize.generate_tokens(io.StringIO(text).readline):
            if token.type in kinds:
                pieces.append(token.string)
    except (tokenize.TokenError, SyntaxError):
        return text  # a file mid-edit: judge all of it
    return "\n".join(pieces)


def _prose(path: Path) -> str:
    text = path.read_text(encoding="utf-8", errors="replace")
    return _python_prose(text) if path.suffix == ".py" else text


def _relative(path: Path) -> str:
    return path.relative_to(ROOT).as_posix()


def test_no_citation_outside_the_repository() -> None:
    found = []
    for path in _scanned_files():
        for _number, line in enumerate(_prose(path).splitlines(), 1):
            for match in OUTSIDE_REFERENCES.finditer(line):
                found.append(f"{_relative(path)}: {match.group(0)!r} in {line.strip()!r}")
    assert not found, "cite docs/ instead:\n" + "\n".join(found)


def test_no_ticket_numbers() -> None:
    found = []
    for path in _scanned_files():
        in_docs = _relative(path).startswith("docs/")
        for line in _prose(path).splitlines():
            allowed = {m.span() for m in UPSTREAM_ISSUE.finditer(line)} if in_docs else set()
            for match in TICKET.finditer(line):
                if any(start <= match.start() < end for start, end in allowed):
                    continue
                found.append(f"{_relative(path)}: {match.group(0)!r} in {line.strip()!r}")
    assert not found, (
        "say the reason in words (upstream bugs: docs/dependencies.md):\n" + "\n".join(found)
    )


def _headings_and_leads(page: Path) -> list[str]:
    text = page.read_text(encoding="utf-8")
    names = [line.lstrip("#").strip() for line in text.splitlines() if line.startswith("#")]
    names += re.findall(r"\*\*([^*]+)\*\*", text)
    return [re.sub(r"[`*]", "", name).strip().lower() for name in names]


def _section_exists(name: str, names: list[str]) -> bool:
    wanted = re.sub(r"[`*]", "", name).strip().lower()
    # A bold lead may carry a number ("1. Targets: ...").
    return any(
        heading == wanted
        or heading.startswith(wanted)
        or re.sub(r"^\d+\.\s*", "", heading).startswith(wanted)
        for heading in names
    )


def _cited_docs(path: Path) -> tuple[set[str], list[tuple[str, str]]]:
    text = _prose(path)
    paths = {match.group(0) for match in DOCS_PATH.finditer(text)}
    sections = []
    for match in SECTION_CITATION.finditer(text):
        sections.append((match.group(1), _one_line(match.group(2))))
        position = match.end()
        while further := FURTHER_SECTION.match(text, position):
            sections.append((match.group(1), _one_line(further.group(1))))
            position = further.end()
    return paths, sections


def test_cited_docs_pages_and_sections_exist() -> None:
    missing = []
    for path in _scanned_files():
        paths, sections = _cited_docs(path)
        for cited in sorted(paths):
            if not (ROOT / cited).exists():
                missing.append(f"{_relative(path)}: {cited} does not exist")
        for page, name in sections:
            if (ROOT / page).is_file() and not _section_exists(
                name, _headings_and_leads(ROOT / page)
            ):
                missing.append(f"{_relative(path)}: {page} has no section {name!r}")
    assert not missing, "\n".join(missing)


@pytest.mark.parametrize(
    ("line", "bad"),
    [
        ("# see reference.md section 3", True),
        ('"""Faults (issue 7)."""', True),
        ("# issues 412/434/624", True),
        ("# github.com/x/y/issues/12", True),
        ('# docs/physics.md, "Torque law"', False),
        ("# the issue is the delay", False),
    ],
)
def test_the_patterns_catch_what_they_should(line: str, bad: bool) -> None:
    assert bool(OUTSIDE_REFERENCES.search(line) or TICKET.search(line)) is bad


def test_upstream_issues_are_allowed_in_docs_with_their_project() -> None:
    line = "| eclipse-zenoh/zenoh-python issue 434, a hang |"
    spans = [m.span() for m in UPSTREAM_ISSUE.finditer(line)]
    assert all(any(s <= t.start() < e for s, e in spans) for t in TICKET.finditer(line))


def test_a_section_citation_is_read_and_checked() -> None:
    text = '# the torque (docs/physics.md,\n#: "Torque law") and "Pitch control"'
    match = SECTION_CITATION.search(text)
    assert match is not None and _one_line(match.group(2)) == "Torque law"
    names = _headings_and_leads(ROOT / "docs" / "physics.md")
    assert _section_exists("Torque law", names) and _section_exists("Frequency", names) is False
