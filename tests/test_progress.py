"""Training's progress bar: on when asked for, off in the book build (MGVN_PROGRESS=0)."""

from __future__ import annotations

import importlib.util
import os
import types
from pathlib import Path

import pytest

from mgvn.a3c import A3CConfig, _Progress, train
from mgvn.scenes.graph import build_graph
from mgvn.scenes.spec import small_room

EXTENSION = Path(__file__).resolve().parents[1] / "book" / "_ext" / "mgvn_book.py"


@pytest.mark.parametrize("requested, environ, shown", [
    (True, {}, True),
    (False, {}, False),
    (True, {"MGVN_PROGRESS": "1"}, True),
    (True, {"MGVN_PROGRESS": ""}, True),
    (False, {"MGVN_PROGRESS": "1"}, False),  # the variable only silences
    (True, {"MGVN_PROGRESS": "0"}, False),
    (True, {"MGVN_PROGRESS": " Off\n"}, False),
    (True, {"MGVN_PROGRESS": "false"}, False),
    (True, {"MGVN_PROGRESS": "no"}, False),
])
def test_bar_is_drawn_when_asked_for_unless_the_environment_silences_it(requested, environ, shown):
    assert _Progress.wanted(requested, environ) is shown


def _book_extension():
    spec = importlib.util.spec_from_file_location("mgvn_book_under_test", EXTENSION)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _fake_app():
    return types.SimpleNamespace(connect=lambda *args: None)


def test_the_book_build_silences_bars_for_the_kernels_it_starts(monkeypatch):
    monkeypatch.delenv("MGVN_PROGRESS", raising=False)
    _book_extension().setup(_fake_app())
    assert not _Progress.wanted(True, os.environ)


def test_the_book_build_keeps_an_explicit_setting(monkeypatch):
    monkeypatch.setenv("MGVN_PROGRESS", "1")
    _book_extension().setup(_fake_app())
    assert os.environ["MGVN_PROGRESS"] == "1"


def _tiny_run():
    room = build_graph(small_room(4, 3, 0))
    cfg = A3CConfig(scene="Small", num_goals=2, num_workers=1, envs_per_worker=2, total_frames=20,
                    threads_per_worker=1, checkpoint_every=10**9)
    return cfg, room


def test_training_draws_its_bar_by_default_and_not_when_silenced(monkeypatch, capsys):
    cfg, room = _tiny_run()
    monkeypatch.delenv("MGVN_PROGRESS", raising=False)
    train(cfg, scene=room)
    drawn = capsys.readouterr().err
    assert "frame" in drawn and "goals" in drawn  # tqdm's unit and the run's description
    monkeypatch.setenv("MGVN_PROGRESS", "0")
    train(cfg, scene=room)
    assert capsys.readouterr().err == ""
