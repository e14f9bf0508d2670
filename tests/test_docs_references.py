"""Every reference in the repository's code and docs can be followed from a clone of it.

Comments, docstrings and docs cite files inside the repository (``docs/…``) or public sources by
name. They must not cite notes that live outside it (a ``../shared`` folder, DESIGN.md,
STYLE.md, ``specs/…``, the old combined ``protocols.md``, "the seed" lecture notes) or the
project's issue numbers; every ``docs/…`` path must exist, every relative Markdown link must
resolve, and every ``docs/X.md §N`` must name a numbered heading of that page.

A path inside another project is written ``owner/repo:path`` (or named in words), which this
test leaves alone.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

pytestmark = pytest.mark.timeout(60)

ROOT = Path(__file__).resolve().parents[1]
SKIP_DIRS = {"__pycache__", "node_modules", "build", "dist"}
THIS = Path(__file__).resolve()

# (name, pattern, where it is allowed: a predicate on the file's path relative to ROOT)
FORBIDDEN: list[tuple[str, re.Pattern[str]]] = [
    ("../shared", re.compile(r"\.\./shared|/work/shared")),
    ("DESIGN.md / STYLE.md / TEAM.md", re.compile(r"\b(?:DESIGN|STYLE|TEAM)\.md\b")),
    ("specs/", re.compile(r"(?<![\w/.-])specs/")),
    ("protocols.md", re.compile(r"(?<![\w/.-])protocols\.md")),
    ("an issue number", re.compile(r"\bissues? #?\d+", re.IGNORECASE)),
    ("spec §", re.compile(r"\bspecs? (?:§|estimator\.md)", re.IGNORECASE)),
    (
        "the seed (lecture)",
        re.compile(
            r"\bseed lecture\b|\bthe seed(?:'s)? (?:lecture|figures?|noise|model|example|MCL"
            r"|landmark|differential|beam|four|simple|sign|step|α|alg)",
            re.IGNORECASE,
        ),
    ),
]
# "zenoh-ros2.md" is only docs/protocols/zenoh-ros2.md.
ZENOH_DOC = re.compile(r"(?<![\w/.-])(?:[\w.-]+/)*zenoh-ros2\.md")
# A docs/ path as code and docs write it; a path inside another project is written
# "owner/repo:docs/..." (the ':' keeps it out) or inside a URL (the '/' before it).
DOCS_PATH = re.compile(r"(?<![\w/.:-])docs/[\w./-]*[\w/]")
SECTION_RUN = re.compile(r"\s*(?:(?:,|/|–|-|and)\s*)?§(\d+(?:\.\d+)*)")
MD_LINK = re.compile(r"\]\(([^)\s]+)\)")
HEADING = re.compile(r"^#{1,6}\s+(\d+(?:\.\d+)*)\.?\s", re.MULTILINE)


def _files() -> list[Path]:
    found = []
    for path in ROOT.rglob("*"):
        rel = path.relative_to(ROOT)
        if any(
            part.startswith(".") or part in SKIP_DIRS or part.endswith(".egg-info")
            for part in rel.parts[:-1]
        ):
            continue
        if path.suffix in (".py", ".md") and path.is_file() and path.resolve() != THIS:
            found.append(path)
    return sorted(found)


FILES = _files()


def _lines(path: Path) -> list[tuple[int, str]]:
    return list(enumerate(path.read_text(encoding="utf-8").splitlines(), start=1))


def _where(path: Path, n: int, line: str) -> str:
    return f"{path.relative_to(ROOT)}:{n}: {line.strip()[:120]}"


def _sections(doc: Path) -> set[str]:
    return set(HEADING.findall(doc.read_text(encoding="utf-8")))


def test_the_scan_sees_the_code_and_the_docs() -> None:
    names = {p.relative_to(ROOT).as_posix() for p in FILES}
    assert "README.md" in names and "drivers/dynamixel/protocol.py" in names
    assert "docs/protocols/opencr.md" in names


def test_no_reference_to_notes_outside_the_repository() -> None:
    bad = []
    for path in FILES:
        in_protocols = path.parent == ROOT / "docs" / "protocols"
        for n, line in _lines(path):
            for name, pattern in FORBIDDEN:
                if pattern.search(line):
                    bad.append(f"{name}: {_where(path, n, line)}")
            for m in ZENOH_DOC.finditer(line):
                if m.group(0) not in (
                    "docs/protocols/zenoh-ros2.md",
                    "protocols/zenoh-ros2.md",
                ) and not (in_protocols and m.group(0) == "zenoh-ros2.md"):
                    bad.append(f"zenoh-ros2.md outside docs/protocols: {_where(path, n, line)}")
    assert not bad, "\n".join(bad)


def test_every_docs_path_exists_and_every_section_is_a_heading() -> None:
    bad = []
    sections: dict[Path, set[str]] = {}
    for path in FILES:
        for n, line in _lines(path):
            for m in DOCS_PATH.finditer(line):
                target = ROOT / m.group(0).rstrip("/.")
                if not target.exists():
                    bad.append(f"missing {m.group(0)}: {_where(path, n, line)}")
                    continue
                if target.suffix != ".md":
                    continue
                rest = line[m.end() :]
                while (s := SECTION_RUN.match(rest)) is not None:
                    if target not in sections:
                        sections[target] = _sections(target)
                    if s.group(1) not in sections[target]:
                        bad.append(f"no §{s.group(1)} in {m.group(0)}: {_where(path, n, line)}")
                    rest = rest[s.end() :]
    assert not bad, "\n".join(bad)


def test_every_relative_markdown_link_resolves() -> None:
    bad = []
    for path in FILES:
        if path.suffix != ".md":
            continue
        for n, line in _lines(path):
            for m in MD_LINK.finditer(line):
                target = m.group(1).split("#", 1)[0]
                if not target or re.match(r"[a-z][a-z0-9+.-]*:", target):
                    continue  # an anchor on the same page, or a URL
                if not (path.parent / target).exists():
                    bad.append(f"broken link {m.group(1)}: {_where(path, n, line)}")
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize(
    ("text", "flagged"),
    [
        ("see protocols.md §2.6", True),
        ("(DESIGN.md)", True),
        ("specs/zenoh-ros2.md §4", True),
        ("as issue 5 §1 asks", True),
        ("the seed's figure", True),
        ("spec §1.5", True),
        ("docs/protocols/opencr.md §6", False),
        ("a seeded generator; the seed's stream", False),
        ("navigation2 pull request #963", False),
    ],
)
def test_the_patterns_catch_what_they_should(text: str, flagged: bool) -> None:
    hits = [name for name, pattern in FORBIDDEN if pattern.search(text)]
    hits += (
        ["zenoh"]
        if any(m.group(0) != "docs/protocols/zenoh-ros2.md" for m in ZENOH_DOC.finditer(text))
        else []
    )
    assert bool(hits) == flagged, hits
