"""Shared fixtures and helpers for foldopt's tests."""

from __future__ import annotations

import pytest

from .helpers import make_problem


@pytest.fixture(scope="session")
def paper_problem():
    return make_problem()


@pytest.fixture(scope="session", autouse=True)
def _fresh_settle_cache(tmp_path_factory):
    """The settled-state cache of the whole session in a fresh folder: tests neither read
    states left by other runs (or other code) nor leave any in the user's cache."""
    import os

    from foldopt.physics import settle

    folder = tmp_path_factory.mktemp("settle-cache")
    old = os.environ.get("FOLDOPT_CACHE")
    os.environ["FOLDOPT_CACHE"] = str(folder)
    settle.clear_memory()
    yield
    if old is None:
        os.environ.pop("FOLDOPT_CACHE", None)
    else:
        os.environ["FOLDOPT_CACHE"] = old
