"""The batch engine as the executor sees it: one run (``simulate_cloth``'s signature), and the
batched form that takes every job of the engine at once.

:func:`simulate_batch_cloth` is the engine the registry names ``"batch"``; its ``batched``
attribute, :func:`simulate_members`, is what :func:`foldopt.execution.jobs.run_jobs` calls with
all of a batch's jobs. That form ``keeps_samples``: each member's run is made with only the
samples its job sends back (``keep_from_s``, ``keep_every``, as
:func:`foldopt.physics.run.kept_samples` picks them), as its chunk of the batch ends, so that a
batch of fold runs that keep only the fold phase never holds the members' full runs; and its
``each`` attribute, :func:`each_member`, gives the entries one by one as they are made, so that
a caller that keeps less than the runs never holds the batch's (``Runner.run(keep=False)``).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import closing

import numpy as np

from .batch_engine import Member, each_batch_run, simulate_batch
from .batch_material import material_free
from .run import each_once
from .settings import PhysicsRun, PhysicsSettings

__all__ = ["each_member", "simulate_batch_cloth", "simulate_members"]


def simulate_batch_cloth(
    rows: int,
    cols: int,
    link_m: float,
    hand_t: np.ndarray,
    hand_pos: np.ndarray,
    settings: PhysicsSettings | None = None,
    horizon_s: float = 0.0,
    sample_dt_s: float = 0.001,
    progress: bool = False,
    *,
    cache: bool = True,
    cache_dir: str | os.PathLike | None = None,
    perturb_m: float = 0.0,
    seed: int | None = None,
    keep_from_s: float = 0.0,
    keep_every: int = 1,
) -> PhysicsRun:
    """``simulate_cloth`` (same signature and result) by the batch engine, one member; with
    ``keep_from_s`` and ``keep_every`` (:class:`~foldopt.physics.batch_engine.Member`'s) only
    those samples.

    ``progress`` is accepted and ignored (the run is one compiled call).

    Raises:
        PhysicsError: On invalid input or divergence.
    """
    member = Member(hand_t, hand_pos, perturb_m, seed, None, keep_from_s, keep_every)
    (run,) = simulate_batch(
        rows,
        cols,
        link_m,
        [member],
        settings,
        horizon_s,
        sample_dt_s,
        cache=cache,
        cache_dir=cache_dir,
    )
    if isinstance(run, Exception):
        raise run
    return run


def _group_key(member: dict) -> tuple:
    """What the members of one ``simulate_batch`` call share."""
    return (
        int(member["rows"]),
        int(member["cols"]),
        float(member["link_m"]),
        material_free(member.get("settings") or PhysicsSettings()),
        float(member.get("horizon_s", 0.0)),
        float(member.get("sample_dt_s", 0.001)),
    )


def _member(member: dict) -> Member:
    return Member(
        member["hand_t"],
        member["hand_pos"],
        float(member.get("perturb_m", 0.0)),
        member.get("seed"),
        member.get("settings") or PhysicsSettings(),
        member.get("keep_from_s", 0.0),  # checked by simulate_batch, naming the member
        member.get("keep_every", 1),
    )


def simulate_members(members: list[dict]) -> list[PhysicsRun | Exception]:
    """The batched form of the engine (:func:`foldopt.execution.jobs.run_jobs` calls it with
    every job of this engine): ``members`` are dicts of :func:`simulate_batch_cloth`'s keyword
    arguments; those that share the grid, settings, horizon and sample step run in one
    :func:`~foldopt.physics.batch_engine.simulate_batch` call (of any durations). One entry per
    member, in order: its run (its kept samples only), or the error that ended it (a whole
    call's error for each member of that call)."""
    out: list = [None] * len(members)
    for n, run in each_member(members):
        out[n] = run
    return out


def each_member(members: list[dict]) -> Iterator[tuple[int, object]]:
    """:func:`simulate_members`' entries one by one, ``(n, member n's run or error)``, each as
    it is made (:func:`~foldopt.physics.batch_engine.each_batch_run`): the form of a caller
    that keeps less than the runs. A call's error is the entry of each of its members not
    yet made."""
    groups: dict[tuple, list[int]] = {}
    for n, member in enumerate(members):
        groups.setdefault(_group_key(member), []).append(n)
    for key, indices in groups.items():
        yield from each_once(_group(members, key, indices), indices, "batch engine")


def _group(members: list[dict], key: tuple, indices: list[int]):
    """One ``each_batch_run`` call's runs, ``(n, run)`` by the members' own positions."""
    rows, cols, link_m, settings, horizon_s, sample_dt_s = key
    batch = [_member(members[n]) for n in indices]
    runs = each_batch_run(rows, cols, link_m, batch, settings, horizon_s, sample_dt_s)
    with closing(runs):  # a caller's close stops this call's streams at once
        for m, run in runs:
            yield indices[m], run


simulate_batch_cloth.batched = simulate_members  # type: ignore[attr-defined]
simulate_members.keeps_samples = True  # type: ignore[attr-defined]
simulate_members.each = each_member  # type: ignore[attr-defined]
