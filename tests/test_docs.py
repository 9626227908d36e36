"""The README and docs/ as a newcomer reads them: a short README that links every page, links
that lead somewhere, ``make`` targets that exist, and results marker blocks that ``make
docs-results`` can fill (no results table is pasted by hand)."""

from __future__ import annotations

import re
from collections import Counter
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
DOCS = REPO / "docs"
MAKEFILE = REPO / "Makefile"
MAX_README_LINES = 200

#: The names of the results blocks ``make docs-results`` fills.
RESULT_BLOCKS = frozenset(
    {
        "headline",
        "train-worlds",
        "train-id",
        "train-full-worlds",
        "compare-headline",
        "sweep-ood",
        "sweep-planning",
        "stream-rates",
        "stream-grids-quiet",
        "stream-grids-loaded",
        "soak",
        "model-card",
        "timing",
        "bench-models",
        "bench-mapping",
        "training-levers",
    }
)

#: A block's two lines, each alone on its line, exactly as ``riskcvar.report.docs`` matches them.
OPEN = re.compile(r"<!-- results: ([\w-]+) -->")
CLOSE = re.compile(r"<!-- /results -->")
MARKER = re.compile(r"<!--\s*/?\s*results\b")
FENCE = re.compile(r"^\s*(```|~~~)")
CODE_SPAN = re.compile(r"`[^`\n]+`")
LINK = re.compile(r"!?\[[^\]\n]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
HEADING = re.compile(r"^(#{1,6})\s+(.+?)\s*#*\s*$")
MAKE = re.compile(r"(?<![\w$(-])make\s+([A-Za-z0-9][\w.-]*)")
RULE = re.compile(r"^([A-Za-z0-9][\w.-]*)\s*:(?!=)", re.MULTILINE)


def pages() -> list[Path]:
    return sorted(DOCS.glob("*.md"))


def documents() -> list[Path]:
    return [README, *pages()]


def doc_id(path: Path) -> str:
    return str(path.relative_to(REPO))


def split_code(text: str) -> tuple[list[str], list[str]]:
    """(prose lines, code): the lines outside fenced blocks with their code spans blanked,
    and the code itself -- the fenced blocks' lines and the spans' contents."""
    prose, code, fenced = [], [], False
    for line in text.splitlines():
        if FENCE.match(line):
            fenced = not fenced
            continue
        if fenced:
            code.append(line)
            continue
        code.extend(m.group()[1:-1] for m in CODE_SPAN.finditer(line))
        prose.append(CODE_SPAN.sub("", line))
    return prose, code


def slug(heading: str) -> str:
    """A heading's anchor as GitHub writes it: lower case, punctuation but hyphens and
    underscores dropped, spaces as hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def anchors(path: Path) -> set[str]:
    seen: Counter[str] = Counter()
    out = set()
    prose, _ = split_code(path.read_text().replace("`", ""))
    for line in prose:
        m = HEADING.match(line)
        if m:
            base = slug(m.group(2))
            out.add(base if not seen[base] else f"{base}-{seen[base]}")
            seen[base] += 1
    return out


def relative_links(path: Path) -> list[str]:
    prose, _ = split_code(path.read_text())
    links = [m.group(1) for line in prose for m in LINK.finditer(line)]
    return [t for t in links if "://" not in t and not t.startswith("mailto:")]


def makefile_targets() -> set[str]:
    return set(RULE.findall(MAKEFILE.read_text()))


def test_readme_is_short():
    n = len(README.read_text().splitlines())
    assert n <= MAX_README_LINES, f"README.md has {n} lines, at most {MAX_README_LINES}"


def test_every_docs_page_is_linked_from_the_readme():
    assert pages(), "docs/ holds no pages"
    linked = {(README.parent / t.split("#")[0]).resolve() for t in relative_links(README)}
    missing = [doc_id(p) for p in pages() if p.resolve() not in linked]
    assert not missing, f"README.md links none of {missing}"


@pytest.mark.parametrize("path", documents(), ids=doc_id)
def test_relative_links_lead_to_files_and_headings(path):
    broken = []
    for target in relative_links(path):
        file, _, anchor = target.partition("#")
        dest = (path.parent / file).resolve() if file else path
        if not dest.exists():
            broken.append(f"{target}: no such file")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            broken.append(f"{target}: no heading #{anchor} in {dest.name}")
    assert not broken, f"{doc_id(path)}: " + "; ".join(broken)


@pytest.mark.parametrize("path", documents(), ids=doc_id)
def test_make_targets_named_exist(path):
    known = makefile_targets()
    _, code = split_code(path.read_text())
    named = {m.group(1) for snippet in code for m in MAKE.finditer(snippet)}
    unknown = sorted(named - known)
    assert not unknown, f"{doc_id(path)} names make targets the Makefile lacks: {unknown}"


def test_the_makefile_parses_to_its_targets():
    assert {"train", "test", "venv", "sweep"} <= makefile_targets()


@pytest.mark.parametrize("path", documents(), ids=doc_id)
def test_results_blocks_are_well_formed(path):
    problems, open_at = [], None
    for i, line in enumerate(path.read_text().splitlines(), 1):
        if not MARKER.search(line):
            continue
        opened, closed = OPEN.fullmatch(line), CLOSE.fullmatch(line)
        if opened:
            if open_at is not None:
                problems.append(f"line {i}: a block opens inside the block of line {open_at}")
            if opened.group(1) not in RESULT_BLOCKS:
                problems.append(f"line {i}: unknown block {opened.group(1)!r}")
            open_at = i
        elif closed:
            if open_at is None:
                problems.append(f"line {i}: a block closes that never opened")
            open_at = None
        else:
            problems.append(f"line {i}: not a marker line: {line.strip()!r}")
    if open_at is not None:
        problems.append(f"line {open_at}: the block never closes")
    assert not problems, f"{doc_id(path)}: " + "; ".join(problems)


def blocks(path: Path) -> list[str]:
    return OPEN.findall(path.read_text())


def test_the_readme_has_the_headline_and_the_model_card_its_block():
    assert "headline" in blocks(README)
    assert "model-card" in blocks(DOCS / "model-card.md")


def test_split_code_and_slug_read_markdown_as_github_does():
    prose, code = split_code("a `make x` b\n```\nmake y\n```\n[t](u.md#v)")
    assert prose == ["a  b", "[t](u.md#v)"] and code == ["make x", "make y"]
    assert slug("`make sweep`: held-out environments") == "make-sweep-held-out-environments"
