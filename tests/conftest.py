"""Shared fixtures and helpers for foldopt's tests."""

from __future__ import annotations

import pytest

from foldopt import problem_from_string

PAPER_TOML = """
[cloth]
rows = {rows}
cols = {cols}
link = {link}
{lam_line}
[motion]
duration = {T}
"""


def make_problem(rows=20, cols=20, link=0.02, T=0.4, lam=None, extra=""):
    """A problem built in memory (no file)."""
    lam_line = "" if lam is None else f"lam = {lam}"
    text = PAPER_TOML.format(rows=rows, cols=cols, link=link, T=T, lam_line=lam_line) + extra
    return problem_from_string(text)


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
