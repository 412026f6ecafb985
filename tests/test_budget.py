"""The budget switch MGVN_BUDGET."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from mgvn import budget

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def own_config_dir(monkeypatch, tmp_path):
    """Each test its own, empty, config folder: a budget saved on this machine plays no part."""
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "config"))
    return tmp_path / "config"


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
    for field in ("eval_frames", "eval_episodes_per_goal", "train_frames"):
        assert getattr(s, field) < getattr(b, field) < getattr(f, field), field
    assert s.minutes_per_chapter <= 1  # smoke: every chapter in about a minute
    assert 1 <= s.seeds <= b.seeds <= f.seeds
    for x in (b, f):  # a time is printed only where one was measured
        if x.minutes_per_chapter is None:
            assert "not timed" in x.describe()
        else:
            assert x.minutes_per_chapter > s.minutes_per_chapter
            assert f"up to about {x.minutes_per_chapter:g} min per chapter" in x.describe()
    with pytest.raises(AttributeError):
        s.seeds = 5  # frozen


def test_a_saved_budget_is_read_when_the_variable_is_unset(monkeypatch, own_config_dir):
    monkeypatch.delenv("MGVN_BUDGET", raising=False)
    path = budget.save("Smoke")
    assert path == own_config_dir / "mgvn" / "budget" and path.read_text() == "smoke\n"
    assert budget.current().name == "smoke" and budget.source() == str(path)
    monkeypatch.setenv("MGVN_BUDGET", "full")  # the variable wins
    assert budget.current().name == "full" and budget.source() == "MGVN_BUDGET"
    monkeypatch.delenv("MGVN_BUDGET")
    budget.save(None)
    assert not path.exists() and budget.current().name == "book" and budget.source() == "default"


def test_an_unknown_saved_budget_names_its_file(monkeypatch, own_config_dir):
    monkeypatch.delenv("MGVN_BUDGET", raising=False)
    with pytest.raises(ValueError):
        budget.save("huge")
    assert not budget.config_path().exists()  # nothing written
    budget.config_path().parent.mkdir(parents=True)
    budget.config_path().write_text("huge\n")
    with pytest.raises(ValueError) as err:
        budget.current()
    assert str(budget.config_path()) in str(err.value) and "smoke, book, full" in str(err.value)


def test_the_command_line_saves_a_budget_that_a_new_kernel_reads(own_config_dir):
    env = {k: v for k, v in os.environ.items() if k != "MGVN_BUDGET"}
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    saved = subprocess.run([sys.executable, "-m", "mgvn", "budget", "smoke"], env=env, capture_output=True, text=True)
    assert saved.returncode == 0, saved.stderr
    assert "MGVN_BUDGET=smoke" in saved.stdout
    # a process started afterwards, as JupyterLab starts a kernel, without MGVN_BUDGET
    fresh = subprocess.run([sys.executable, "-c", "import mgvn.budget; print(mgvn.budget.current().name)"],
                           env=env, capture_output=True, text=True)
    assert fresh.stdout.strip() == "smoke", fresh.stderr
    gone = subprocess.run([sys.executable, "-m", "mgvn", "budget", "--unset"], env=env, capture_output=True, text=True)
    assert gone.returncode == 0 and "MGVN_BUDGET=book" in gone.stdout
    assert not (own_config_dir / "mgvn" / "budget").exists()


def test_mgvn_threads_caps_every_learners_torch_threads(monkeypatch):
    from mgvn.runs import threads_for

    monkeypatch.delenv("MGVN_THREADS", raising=False)
    cores = os.cpu_count() or 1
    assert threads_for(1, 0) == cores and threads_for(1, 3) == 3 and threads_for(2, 0) == max(1, cores // 2)
    monkeypatch.setenv("MGVN_THREADS", "1")
    assert threads_for(1, 0) == 1 and threads_for(1, 3) == 1 and threads_for(4, 0) == 1
    for bad in ("0", "-2", "two", ""):  # not a positive integer: no cap
        monkeypatch.setenv("MGVN_THREADS", bad)
        assert threads_for(1, 3) == 3
