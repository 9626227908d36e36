"""Results tables rendered into the docs: a page holds a marker block per table,

    <!-- results: NAME -->
    ...
    <!-- /results -->

and ``render`` replaces what stands between with the table a report wrote
(``REPORT/tables/NAME.md``), so no table of results in the docs is pasted by hand
(``make docs-results``). A block whose table no report has is left as it is, and named."""

from __future__ import annotations

import re
from collections.abc import Iterable
from pathlib import Path

from riskcvar.io.files import atomic_write_text

BLOCK = re.compile(r"(<!-- results: ([\w-]+) -->\n)(.*?)(<!-- /results -->)", re.S)


def collect_tables(report_dirs: Iterable[Path]) -> dict[str, str]:
    """NAME -> table of every ``tables/NAME.md`` under the report directories (a later
    directory's table replaces an earlier one's)."""
    out = {}
    for d in report_dirs:
        for path in sorted(Path(d).rglob("tables/*.md")):
            out[path.stem] = path.read_text().strip()
    return out


def render(pages: Iterable[Path], tables: dict[str, str]) -> tuple[list[str], list[str]]:
    """Fill every page's marker blocks from ``tables``; returns (blocks filled, blocks left:
    ``page: NAME``). Pages are rewritten atomically, and only when a block changed."""
    filled, left = [], []
    for page in pages:
        text = Path(page).read_text()

        def fill(m: re.Match, page: Path = page) -> str:
            name = m.group(2)
            if name not in tables:
                left.append(f"{page}: {name}")
                return m.group(0)
            filled.append(f"{page}: {name}")
            return f"{m.group(1)}{tables[name]}\n{m.group(4)}"

        new = BLOCK.sub(fill, text)
        if new != text:
            atomic_write_text(Path(page), new)
    return filled, left
