"""The baselines' settings and their sources, read from the table in each module's docstring.

Each baseline module (:mod:`.dqn`, :mod:`.icm`, :mod:`.tdvn`) states its settings once, as a
reStructuredText simple table in its docstring (setting, value, source). The book shows
those tables as they are (:func:`settings_markdown`), so that the settings, where each
comes from and how it was scaled to this task have one home: the module.
"""

from __future__ import annotations

import re
from types import ModuleType

_RULE = re.compile(r"^ *=+( +=+)+ *$")


def settings_table(module: ModuleType | str) -> tuple[list[str], list[list[str]]]:
    """``(header, rows)`` of the first simple table in ``module``'s docstring (or in the string given).

    A row's cells are cut at the columns of the table's rules; a line whose first cell is
    empty continues the row above, each of its cells joined to the one above with a space.
    Raises ``ValueError`` when the docstring has no complete table.
    """
    doc = module if isinstance(module, str) else (module.__doc__ or "")
    lines = doc.splitlines()
    rules = [i for i, line in enumerate(lines) if _RULE.match(line)]
    if len(rules) < 3:
        name = "the text" if isinstance(module, str) else module.__name__
        raise ValueError(f"{name}: no simple table (three rules of '=') in the docstring")
    top, below_header, bottom = rules[:3]
    starts = [m.start() for m in re.finditer(r"=+", lines[top])]

    def cells(line: str) -> list[str]:
        bounds = starts[1:] + [None]
        return [line[a:b].strip() for a, b in zip(starts, bounds)]

    header = [" ".join(c) for c in zip(*(cells(l) for l in lines[top + 1:below_header]))]
    rows: list[list[str]] = []
    for line in lines[below_header + 1:bottom]:
        if not line.strip():
            continue
        c = cells(line)
        if c[0] or not rows:
            rows.append(c)
        else:
            rows[-1] = [f"{a} {b}".strip() for a, b in zip(rows[-1], c)]
    return [h.strip() for h in header], rows


def _markdown_cell(text: str) -> str:
    text = re.sub(r":(?:mod|func|class|meth|data):`~?\.?([^`]+)`", r"``\1``", text)  # Sphinx roles: the name
    return text.replace("``", "`").replace("|", "\\|")


def settings_markdown(module: ModuleType | str) -> str:
    """The settings table of ``module``'s docstring as a Markdown table (inline code kept)."""
    header, rows = settings_table(module)
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(_markdown_cell(c) for c in row) + " |" for row in rows]
    return "\n".join(out)
