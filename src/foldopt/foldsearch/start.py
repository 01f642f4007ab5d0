"""Where a fold search starts: a point in the unit cube of the motion family's parameters.

The start point is the search stage's first candidate (:mod:`~foldopt.foldsearch.search`): an
earlier fold's best motion (``foldopt fold --start``, :func:`start_from`), else the problem's
``[search] start`` motion (:func:`start_of`), else the paper's motion in outline
(:func:`default_start`); :func:`start_point` chooses.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ..errors import DataError, ProblemError
from .family import RETURN_PARAMETERS, MotionFamily

__all__ = ["default_start", "no_return", "start_from", "start_of", "start_point"]


def default_start(family: MotionFamily) -> np.ndarray:
    """The search's start point in the unit cube: the paper's fold motion in outline.

    The sliders pull back towards the body (-x) by 0.35 m, or as far as their range lets them;
    the wrists swing to the far end of their range; the ramps are moderate, the stop hard; no
    return (:func:`no_return`).
    """
    start = family.start
    p = np.array(
        [
            max(start[0] - 0.35, family.lower[0]),
            0.6,
            0.3,
            1.0,
            family.lower[4]
            if start[1] > 0.5 * (family.lower[4] + family.upper[4])
            else family.upper[4],
            0.5,
            0.3,
            0.5,
        ]
    )
    p = np.r_[p, list(no_return(family, p[4]).values())] if family.has_return else p
    return family.to_unit(np.clip(p, family.lower, family.upper))


def no_return(family: MotionFamily, wrist_end_rad: float) -> dict[str, float]:
    """The return parameters (:data:`~foldopt.foldsearch.family.RETURN_PARAMETERS`) that
    make a return-family motion its pull-and-swing motion, whose first wrist knot is at
    ``wrist_end_rad``: the second knot there too (a move of no distance), moderate ramps, no
    pause."""
    accel = float(np.clip(0.3, family.lower[9], family.upper[9]))
    return dict(zip(RETURN_PARAMETERS, (float(wrist_end_rad), accel, 0.0), strict=True))


def start_of(family: MotionFamily, params: dict, where: str, error=ProblemError) -> np.ndarray:
    """The unit-cube point of a start motion given by its parameters by name
    (``family.parameters``; ``duration_s`` and other extra keys, as an earlier ``fold.json``
    holds them, are ignored; a second wrist knot is refused where the family has none). A
    return family's start may give only the eight of
    :data:`~foldopt.foldsearch.family.PARAMETERS` (a pull-and-swing fold): then it has no
    return (:func:`no_return`).

    Raises:
        ``error`` (ProblemError): A parameter missing, not a finite number, or outside this
            problem's family (another problem's limits); the message names ``where``.
    """
    params = dict(params)
    missing = [name for name in family.parameters if name not in params]
    if family.has_return and set(missing) == set(RETURN_PARAMETERS):
        wrist_end = params["wrist_end_rad"]  # a bad value is reported below, by its name
        knot = wrist_end if isinstance(wrist_end, (int, float)) else family.lower[4]
        params = no_return(family, knot) | params
        missing = []
    if missing:
        raise error(f"{where}: the start motion lacks {', '.join(missing)}")
    back = params.get(RETURN_PARAMETERS[0], params["wrist_end_rad"])
    if not family.has_return and back != params["wrist_end_rad"]:
        raise error(
            f"{where}: the start motion has a second wrist knot ({RETURN_PARAMETERS[0]} = "
            f'{back!r}), which this family has not: set [search] family = "pull-swing-return"'
        )
    values = []
    for name, lo, hi in zip(family.parameters, family.lower, family.upper, strict=True):
        v = params[name]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise error(f"{where}: start parameter {name} = {v!r} is not a finite number")
        if not lo - 1e-9 <= v <= hi + 1e-9:
            raise error(
                f"{where}: start parameter {name} = {v!r} is not within this problem's range "
                f"[{lo:.6g}, {hi:.6g}]"
            )
        values.append(float(v))
    return family.to_unit(values)


def start_point(problem, family: MotionFamily, start=None) -> np.ndarray:
    """The search's start point: an earlier fold's (``start``, :func:`start_from`), else
    ``[search] start`` (:func:`start_of`), else :func:`default_start`.

    Raises:
        DataError: A ``start`` fold that cannot be read or does not fit this problem.
        ProblemError: A ``[search] start`` that does not fit this problem.
    """
    if start is not None:
        return start_from(family, start)
    if problem.search.start is not None:
        return start_of(family, problem.search.start, f"{problem.source}: [search] start")
    return default_start(family)


def current_params(summary: dict):
    """The parameters of the motion a fold folder holds now, from its ``fold.json``
    (``summary``): the learning loop's (``learning.params``, :mod:`foldopt.learn`) once it has
    run, else the search's best (``best.params``).

    Raises:
        KeyError, TypeError: Neither is there.
    """
    learning = summary.get("learning") or {}
    return learning.get("params") or summary["best"]["params"]


def start_from(family: MotionFamily, path) -> np.ndarray:
    """A start point in the unit cube: an earlier fold's motion (:func:`current_params` of its
    ``fold.json``, or of the folder that holds it), for example to make a found fold robust in
    a second search.

    Raises:
        DataError: No readable ``fold.json``, no ``best.params`` in it, or a parameter missing,
            not finite or outside this problem's family (:func:`start_of`).
    """
    path = Path(path)
    file = path / "fold.json" if path.is_dir() else path
    try:
        params = current_params(json.loads(file.read_text()))
    except OSError as exc:
        raise DataError(f"{file}: cannot read the start fold ({exc.strerror or exc})") from exc
    except (ValueError, KeyError, TypeError) as exc:
        raise DataError(f"{file}: not a fold.json with best.params ({exc!r})") from exc
    if not isinstance(params, dict):
        raise DataError(f"{file}: best.params is not a table of the motion's parameters")
    return start_of(family, params, str(file), DataError)
