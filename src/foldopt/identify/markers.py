"""Marker files: the long CSV format of recorded markers, read, written and built in memory.

Format: one row per marker sample, header ``t,i,j,x,y,z`` (extra columns are ignored)::

    t,i,j,x,y,z
    0.000,1,1,0.0,0.0,0.0
    0.000,1,20,0.0,0.38,0.0
    0.000,5,3,0.0,0.04,-0.08
    ...

``t`` in s, ``i`` (row, away from the grasped edge) and ``j`` (column, along it) grid indices
from 1, ``x, y, z`` in m. Any subset of the grid's joints may carry markers, and times need not
be the same for every marker: rows are grouped by exact ``t``. The grasped corners ``(1, 1)``
and ``(1, n)`` are the hand trajectories ``r_1, r_2``; only the times at which both are present
are used. A sample with an empty or NaN ``x``, ``y`` or ``z`` is skipped and counted, and so is
every sample at a time without both corners. An empty or binary (not UTF-8 text) file, a
missing column, an unparsable number, a missing or non-finite ``t``, ``i``/``j`` outside the
grid or a repeated ``(t, i, j)`` is a :class:`~foldopt.errors.DataError`.
"""

from __future__ import annotations

import csv
import io
import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import DataError
from ..util import atomic_write_text

COLUMNS = ("t", "i", "j", "x", "y", "z")
MIN_TIMES = 3  #: fewest time samples with markers (fit-lambda's window, a fit-physics trial)


@dataclass(frozen=True)
class MarkerData:
    """Recorded markers on a ``rows x cols`` grid.

    Attributes:
        t: Times at which both grasped corners are present (s, file time base), shape (K,),
            increasing.
        hands: The corners ``(1, 1)`` and ``(1, n)`` as measured: hand trajectories
            ``r_1, r_2`` (m), shape (K, 2, 3).
        k: Time index into ``t`` of each non-corner marker sample, shape (P,).
        ij: Grid indices ``(i, j)`` from 1 of each sample, shape (P, 2).
        xyz: Marker positions (m), shape (P, 3), finite.
        skipped: Samples (rows) not used: an empty or NaN ``x/y/z``, or at a time without both
            corners.
        source: Where the data came from (a path, or a label).
        rows: m of the grid.
        cols: n of the grid.
    """

    t: np.ndarray
    hands: np.ndarray
    k: np.ndarray
    ij: np.ndarray
    xyz: np.ndarray
    skipped: int
    source: str
    rows: int
    cols: int

    @property
    def marker_count(self) -> int:
        """Distinct non-corner markers observed."""
        return len(np.unique(self.ij[:, 0] * (self.cols + 1) + self.ij[:, 1]))


def _group(t, i, j, xyz, rows: int, cols: int, where: str, lines=None) -> MarkerData:
    """Group long-format samples by time into a :class:`MarkerData` (see the module doc)."""

    def line(p: int) -> str:
        return f"line {lines[p]}" if lines is not None else f"sample {p}"

    n = len(t)
    for name, v, hi in (("i", i, rows), ("j", j, cols)):
        bad = np.nonzero((v < 1) | (v > hi))[0]
        if bad.size:
            p = int(bad[0])
            raise DataError(f"{where}: {line(p)}: {name} = {v[p]} is outside 1..{hi}")
    times, inv = np.unique(t, return_inverse=True)
    code = (inv * (rows + 1) + i) * (cols + 1) + j
    order = np.argsort(code, kind="stable")
    repeat = order[1:][code[order][1:] == code[order][:-1]]
    if repeat.size:
        p = int(repeat.min())
        raise DataError(f"{where}: {line(p)}: marker ({i[p]}, {j[p]}) repeated at t = {t[p]:g} s")
    valid = np.all(np.isfinite(xyz), axis=1)
    corner = [(i == 1) & (j == 1), (i == 1) & (j == cols)]
    present = np.zeros((2, len(times)), bool)
    for h in (0, 1):
        if not np.any(corner[h] & valid):
            raise DataError(
                f"{where}: corner (1, {1 if h == 0 else cols}) (hand {h + 1}) has no sample"
            )
        present[h, inv[corner[h] & valid]] = True
    used = present[0] & present[1]
    K = int(used.sum())
    if K < MIN_TIMES:
        raise DataError(
            f"{where}: both corners are present at only {K} time(s), need at least {MIN_TIMES}"
        )
    new_index = np.cumsum(used) - 1
    hands = np.empty((K, 2, 3))
    for h in (0, 1):
        sel = corner[h] & valid & used[inv]
        hands[new_index[inv[sel]], h] = xyz[sel]
    keep = valid & used[inv] & ~corner[0] & ~corner[1]
    order = np.lexsort((j[keep], i[keep], inv[keep]))
    return MarkerData(
        t=times[used],
        hands=hands,
        k=new_index[inv[keep]][order],
        ij=np.column_stack([i[keep], j[keep]])[order].astype(int),
        xyz=xyz[keep][order],
        skipped=int(n - 2 * K - keep.sum()),
        source=where,
        rows=rows,
        cols=cols,
    )


def _column(values: list[str], name: str, path, lines: list[int], missing_ok: bool) -> np.ndarray:
    """Parse one CSV column to floats; empty fields are NaN where ``missing_ok``."""
    try:
        return np.array(values, dtype=float)
    except ValueError:
        pass
    out = np.empty(len(values))
    for p, s in enumerate(values):
        s = s.strip()
        if not s and missing_ok:
            out[p] = math.nan
            continue
        try:
            out[p] = float(s)
        except ValueError:
            what = "empty" if not s else f"not a number ({s!r})"
            raise DataError(f"{path}: line {lines[p]}, column {name}: {what}") from None
    return out


def _read_text(path: Path) -> str:
    """The file's text (UTF-8, a leading BOM dropped), or a one-line DataError naming it."""
    try:
        text = path.read_text(encoding="utf-8-sig")  # a spreadsheet export may carry a BOM
    except OSError as exc:
        raise DataError(f"{path}: cannot read marker file ({exc.strerror})") from None
    except UnicodeDecodeError as exc:
        raise DataError(
            f"{path}: not a text file (byte {exc.start} is not UTF-8); a marker file is a CSV "
            "t,i,j,x,y,z"
        ) from None
    if "\0" in text:
        raise DataError(
            f"{path}: not a text file (it holds NUL bytes); a marker file is a CSV t,i,j,x,y,z"
        )
    return text


def read_markers(path: str | Path, rows: int, cols: int) -> MarkerData:
    """Read a marker CSV (format in the module docstring).

    Args:
        path: The CSV file.
        rows: m of the cloth's grid.
        cols: n of the cloth's grid.

    Raises:
        DataError: Unreadable, binary or empty file, missing column, unparsable number, NaN ``t``,
            ``i``/``j`` off the grid, repeated sample, corners missing.
    """
    path = Path(path)
    text = _read_text(path)
    reader = csv.reader(io.StringIO(text))
    header = next(reader, None)
    if not header or not any(h.strip() for h in header):
        raise DataError(f"{path}: empty marker file")
    header = [h.strip().lower() for h in header]
    missing = [c for c in COLUMNS if c not in header]
    if missing:
        raise DataError(f"{path}: missing column(s) {', '.join(missing)} (need t,i,j,x,y,z)")
    where = [header.index(c) for c in COLUMNS]
    v = _fast_columns(text, where, len(header))
    if v is not None:
        return _checked(v, list(range(2, len(v["t"]) + 2)), path, rows, cols)
    fields: list[list[str]] = []
    lines: list[int] = []
    for row in reader:
        if not row or not any(f.strip() for f in row):
            continue
        if len(row) < len(header):
            raise DataError(
                f"{path}: line {reader.line_num} has {len(row)} fields, header has {len(header)}"
            )
        fields.append([row[c] for c in where])
        lines.append(reader.line_num)
    if not fields:
        raise DataError(f"{path}: no data rows")
    cols_text = list(zip(*fields, strict=True))
    v = {
        name: _column(list(cols_text[c]), name, path, lines, missing_ok=name in "xyz")
        for c, name in enumerate(COLUMNS)
    }
    return _checked(v, lines, path, rows, cols)


def _fast_columns(text: str, where: list[int], width: int) -> dict[str, np.ndarray] | None:
    """The columns by numpy's C parser, or None when anything is unusual.

    Unusual: a blank or short line, an empty field, quotes, text. The careful path then finds
    and names the problem.
    """
    body = text.split("\n", 1)[1] if "\n" in text else ""
    if not body.strip() or "\n\n" in body.rstrip("\n") or '"' in body:
        return None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            data = np.loadtxt(io.StringIO(body), delimiter=",", ndmin=2, dtype=float, comments=None)
    except ValueError:
        return None
    if data.shape[1] != width:
        return None
    return {name: data[:, c] for name, c in zip(COLUMNS, where, strict=True)}


def _checked(v: dict[str, np.ndarray], lines: list[int], path, rows: int, cols: int):
    """Check parsed columns (finite t, integer i/j, no infinite x/y/z) and group them."""
    for name in ("t", "i", "j"):
        bad = np.nonzero(~np.isfinite(v[name]))[0]
        if bad.size:
            raise DataError(f"{path}: line {lines[bad[0]]}, column {name}: NaN or infinite")
    for name in ("i", "j"):
        bad = np.nonzero(v[name] != np.round(v[name]))[0]
        if bad.size:
            p = int(bad[0])
            raise DataError(
                f"{path}: line {lines[p]}, column {name}: not an integer ({v[name][p]})"
            )
    xyz = np.column_stack([v["x"], v["y"], v["z"]])
    bad = np.nonzero(np.isinf(xyz).any(axis=1))[0]
    if bad.size:
        raise DataError(f"{path}: line {lines[bad[0]]}: infinite x/y/z")
    i, j = v["i"].astype(int), v["j"].astype(int)
    return _group(v["t"], i, j, xyz, rows, cols, str(path), lines)


def _table(t, cloth, joints, where: str) -> np.ndarray:
    """Long-format rows ``(t, i, j, x, y, z)``, shape (K * J, 6), ordered by t, i, j."""
    t = np.asarray(t, float)
    cloth = np.asarray(cloth, float)
    if cloth.ndim != 4 or cloth.shape[0] != len(t) or cloth.shape[3] != 3:
        raise DataError(f"{where}: cloth must be (K, rows, cols, 3) with K = {len(t)} samples")
    _, rows, cols, _ = cloth.shape
    if joints is None:
        ij = np.argwhere(np.ones((rows, cols), bool)) + 1
    else:
        ij = np.array(sorted({(1, 1), (1, cols), *((int(a), int(b)) for a, b in joints)}))
        if np.any(ij < 1) or np.any(ij[:, 0] > rows) or np.any(ij[:, 1] > cols):
            raise DataError(f"{where}: joints must lie within 1..{rows} x 1..{cols}")
    K, J = len(t), len(ij)
    out = np.empty((K, J, 6))
    out[..., 0] = t[:, None]
    out[..., 1:3] = ij[None]
    out[..., 3:] = cloth[:, ij[:, 0] - 1, ij[:, 1] - 1]
    return out.reshape(K * J, 6)


def markers_from_cloth(t, cloth, joints=None, source: str = "<memory>") -> MarkerData:
    """:class:`MarkerData` from a sampled cloth, as if written and read back.

    Args:
        t: Times (s), shape (K,).
        cloth: Joint positions (m), shape (K, rows, cols, 3); NaN marks a missing sample.
        joints: ``(i, j)`` pairs from 1 that carry markers (default all); the corners are
            always included.
        source: A label for messages.
    """
    tab = _table(t, cloth, joints, source)
    rows, cols = np.shape(cloth)[1:3]
    ij = tab[:, 1:3].astype(int)
    return _group(tab[:, 0], ij[:, 0], ij[:, 1], tab[:, 3:], rows, cols, source)


def write_markers(path: str | Path, t, cloth, joints=None) -> None:
    """Write a sampled cloth as a marker CSV (format in the module docstring), atomically.

    Args:
        path: The CSV file.
        t: Times (s), shape (K,).
        cloth: Joint positions (m), shape (K, rows, cols, 3); NaN is written as ``nan`` (a
            missing sample).
        joints: ``(i, j)`` pairs from 1 to write (default all); the corners ``(1, 1)`` and
            ``(1, n)``, the hand trajectories, are always written.
    """
    tab = _table(t, cloth, joints, str(path))
    buf = io.StringIO()
    buf.write(",".join(COLUMNS) + "\n")
    np.savetxt(buf, tab, delimiter=",", fmt=["%.15g", "%d", "%d", "%.10g", "%.10g", "%.10g"])
    atomic_write_text(Path(path), buf.getvalue())
