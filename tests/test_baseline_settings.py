"""The baselines' settings tables (mgvn.baselines.settings): parsing, Markdown, and agreement with the configs."""

import dataclasses
import re

import pytest

from mgvn.baselines import dqn, icm, tdvn
from mgvn.baselines.dqn import DQNConfig
from mgvn.baselines.settings import settings_markdown, settings_table

TABLE = """Intro text.

=====  =========  ==============
name   value      source
=====  =========  ==============
``a``  1,000      paper A,
                  section 2
b      x | y      code
=====  =========  ==============

Later text, and a second table that is not read:

===  ===
c    d
===  ===
"""


def test_a_constructed_table_is_cut_at_its_columns_and_continuation_lines_join_the_row_above():
    header, rows = settings_table(TABLE)
    assert header == ["name", "value", "source"]
    assert rows == [["``a``", "1,000", "paper A, section 2"], ["b", "x | y", "code"]]


def test_markdown_keeps_inline_code_and_escapes_the_column_bar():
    md = settings_markdown(TABLE).splitlines()
    assert md[0] == "| name | value | source |"
    assert md[1] == "|---|---|---|"
    assert md[2] == "| `a` | 1,000 | paper A, section 2 |"
    assert md[3] == "| b | x \\| y | code |"


def test_a_docstring_without_a_table_names_itself():
    with pytest.raises(ValueError, match="no simple table"):
        settings_table("just text\n=====\n")


@pytest.mark.parametrize("module", [dqn, icm, tdvn], ids=lambda m: m.__name__)
def test_every_baseline_module_has_a_three_column_table_with_sources(module):
    header, rows = settings_table(module)
    assert len(header) == 3 and header[0] == "setting" and header[2].startswith("source")
    assert len(rows) >= 10
    assert all(len(r) == 3 and r[0] and r[1] and r[2] for r in rows), "a row without setting, value or source"


def _number_or_text(text: str):
    try:
        return float(text.replace(",", ""))
    except ValueError:
        return text


def test_the_dqn_table_states_the_defaults_of_dqnconfig():
    """Each row that names one DQNConfig field gives that field's default: the table cannot drift from the code."""
    fields = {f.name: f.default for f in dataclasses.fields(DQNConfig)}
    checked = []
    for setting, value, _ in settings_table(dqn)[1]:
        m = re.fullmatch(r"``(\w+)``(?: \(.*\))?", setting)
        if m is None or m.group(1) not in fields:
            continue
        name = m.group(1)
        want = fields[name]
        got = _number_or_text(value)
        assert got == (float(want) if isinstance(want, (int, float)) else want), f"{name}: table {value}, config {want}"
        checked.append(name)
    assert {"lr", "gamma", "buffer_size", "learning_starts", "target_network_frequency", "her_k"} <= set(checked)
