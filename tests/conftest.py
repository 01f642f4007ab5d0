"""Shared fixtures and helpers for foldopt's tests."""

from __future__ import annotations

import numpy as np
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


def min_jerk(t, T):
    """Min-jerk blend 0 -> 1 over [0, T]."""
    s = np.clip(np.asarray(t) / T, 0, 1)
    return 10 * s**3 - 15 * s**4 + 6 * s**5


@pytest.fixture(scope="session")
def paper_problem():
    return make_problem()
