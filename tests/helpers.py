"""Helpers shared by the tests: problems made in memory and hand paths. Fixtures live in
``conftest.py``."""

from __future__ import annotations

import numpy as np

from foldopt import Trajectory, problem_from_string
from foldopt.trajectory import min_jerk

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


def arc_problem(
    rows=12,
    cols=4,
    link=0.02,
    T=0.3,
    lam=None,
    start_deg=90.0,
    sweep=-90.0,
    top=None,
    center=(0.0, -0.1),
    extra="",
    knots=41,
):
    """An arc as long as the cloth (from c_1 at its top, or about ``center``), in memory."""
    length = (rows - 1) * link
    radius = length / np.radians(abs(sweep))
    if top is not None:
        center = (0.0, top - radius)
    lam = lam if lam is not None else T / length
    text = f"""
[cloth]
rows = {rows}
cols = {cols}
link = {link}
lam = {lam}
[motion]
duration = {T}
[target]
shape = "arc"
center = [{center[0]}, {center[1]}]
radius = {radius}
start_deg = {start_deg}
end_deg = {start_deg + sweep}
[solver]
knots = {knots}
{extra}
"""
    return problem_from_string(text, where="generated.toml")


# a 6 x 6 cloth, a 0.1 s motion, a 0.05 s fold horizon, a 0.05 s settle: ~0.3 s per run
#: A fold problem of the paper's cloth: the capture goal, a free duration, a start grasp.
FOLD_TOML = """
[cloth]
rows = 20
cols = 20
link = 0.02
lam = 1.05
[motion]
duration = "free"
min = 0.15
max = 0.6
[start]
grasp = [0.2, -0.2]
[fold]
goal = "capture"
"""


SWING_TOML = """
[cloth]
rows = 6
cols = 6
link = 0.03
[motion]
duration = 0.1
[target]
shape = "arc"
center = [0.0, -0.05]
radius = 0.0955
start_deg = 90.0
end_deg = 0.0
[fold]
horizon = 0.05
[physics]
settle = 0.05
"""


def swing(T: float = 0.1) -> Trajectory:
    """Both sliders back 0.08 m and both wrists over 0.6 rad, min-jerk, at 1 kHz (within the
    robot's limits)."""
    t = np.arange(round(T * 1000) + 1) / 1000.0
    s = t / T
    b = min_jerk(s)
    q = np.column_stack([0.04 - 0.08 * b, 0.3 - 0.6 * b, 0.04 - 0.08 * b, 0.3 - 0.6 * b])
    return Trajectory(t, q)


#: A 5 x 5 cloth, a line target, a short settle: the command line's tests.
LINE_TOML = (
    "[cloth]\nrows = 5\ncols = 5\nlink = 0.03\n[motion]\nduration = 0.2\n[target]\n"
    'shape = "line"\nstart = [0.0, 0.0]\nend = [0.12, 0.0]\n[fold]\nhorizon = 0.02\n'
    "[physics]\nsettle = 0.05\n"
)


#: Where the grasped edge's first corner hangs in the physics tests (m).
START = np.array([0.1, -0.1, 1.0])


def min_jerk_hands(cols, link, duration, move, squeeze=0.0, dt=0.001, start=START):
    """Hand samples: both hands move by ``move`` (m, a 3-vector) from ``start`` with a min-jerk
    profile over ``duration`` (s); ``squeeze`` (m) brings each hand that much towards the
    middle (a mirror-symmetric motion). Returns ``t`` (K,) and the positions (K, 2, 3)."""
    t = np.linspace(0.0, duration, round(duration / dt) + 1)
    shape = min_jerk(t / duration)
    pos = np.empty((t.size, 2, 3))
    pos[:, 0] = start
    pos[:, 1] = start + [0.0, (cols - 1) * link, 0.0]
    pos += (shape[:, None] * np.asarray(move, float))[:, None, :]
    pos[:, 0, 1] += squeeze * shape
    pos[:, 1, 1] -= squeeze * shape
    return t, pos
