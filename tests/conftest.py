"""Shared fixtures: scenes come from the default disk cache (``~/.cache/mgvn``), so each
category is built once per machine, not once per test run."""

from __future__ import annotations

import pytest

from mgvn.scenes import CATEGORIES, load_scene


@pytest.fixture(scope="session")
def scene():
    """``scene(category, seed=0) -> SceneGraph``, memoised by :func:`load_scene`."""

    def get(category: str, seed: int = 0):
        return load_scene(category, seed)

    return get


@pytest.fixture(scope="session")
def bathroom(scene):
    """The smallest room (about 180 states): the default for behaviour tests."""
    return scene("Bathroom", 0)


@pytest.fixture(scope="session", params=CATEGORIES)
def any_scene(request, scene):
    """Each of the four categories' seed-0 room in turn."""
    return scene(request.param, 0)


def pytest_configure(config):
    config.addinivalue_line("markers", "book: builds the whole book at MGVN_BUDGET=smoke (slow)")
    config.addinivalue_line("markers", "learning: trains an agent to a threshold on a tiny task (about a minute each)")
