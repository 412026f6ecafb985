"""The budget switch MGVN_BUDGET."""

from __future__ import annotations

import pytest

from mgvn import budget


def test_default_is_book(monkeypatch):
    monkeypatch.delenv("MGVN_BUDGET", raising=False)
    assert budget.current().name == "book" == budget.DEFAULT
    monkeypatch.setenv("MGVN_BUDGET", "")
    assert budget.current().name == "book"


@pytest.mark.parametrize("value, name", [("smoke", "smoke"), ("book", "book"), ("full", "full"),
                                         (" Full\n", "full"), ("SMOKE", "smoke")])
def test_parsing(monkeypatch, value, name):
    monkeypatch.setenv("MGVN_BUDGET", value)
    b = budget.current()
    assert b.name == name and b is budget.get(name)
    assert b.describe().startswith(f"MGVN_BUDGET={name}:")


@pytest.mark.parametrize("value", ["huge", "smoke2", "0"])
def test_bad_value_names_the_choices(monkeypatch, value):
    monkeypatch.setenv("MGVN_BUDGET", value)
    with pytest.raises(ValueError) as err:
        budget.current()
    assert repr(value) in str(err.value) and "smoke, book, full" in str(err.value)


def test_budgets_grow():
    s, b, f = (budget.get(n) for n in budget.BUDGETS)
    for field in ("eval_frames", "eval_episodes_per_goal", "train_frames", "minutes_per_chapter"):
        assert getattr(s, field) < getattr(b, field) < getattr(f, field), field
    assert s.minutes_per_chapter <= 1  # smoke: every chapter under a minute
    with pytest.raises(AttributeError):
        s.seeds = 5  # frozen
