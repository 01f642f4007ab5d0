"""What every cloth engine shares: the same refusal of bad input, by name."""

from __future__ import annotations

import numpy as np
import pytest

from foldopt.errors import PhysicsError
from foldopt.physics import ENGINE_NAMES, resolve_engine

from ..helpers import START


def _good():
    t = np.array([0.0, 0.001])
    return t, np.repeat(np.stack([START, START + [0, 0.1, 0]])[None], 2, axis=0)


@pytest.mark.parametrize("engine", ENGINE_NAMES)
@pytest.mark.parametrize(
    ("change", "message"),
    [
        (dict(rows=1), "rows"),
        (dict(cols=2.0), "cols"),
        (dict(link_m=0.0), "link_m"),
        (dict(link_m=float("nan")), "link_m"),
        (dict(hand_t=np.array([0.0, 0.001, 0.002])), "shape"),
        (dict(hand_pos=np.zeros((2, 3))), "shape"),
        (dict(hand_pos=np.full((2, 2, 3), np.nan)), "NaN"),
        (dict(hand_t=np.array([0.001, 0.002])), r"hand_t\[0\]"),
        (dict(hand_t=np.array([0.0, 0.0])), "increasing"),
        (dict(horizon_s=-1.0), "horizon_s"),
        (dict(sample_dt_s=0.0), "sample_dt_s"),
        (dict(settings="fast"), "PhysicsSettings"),
    ],
)
def test_bad_input_raises_one_line(engine, change, message):
    t, pos = _good()
    args = dict(rows=3, cols=3, link_m=0.05, hand_t=t, hand_pos=pos) | change
    with pytest.raises(PhysicsError, match=message) as err:
        resolve_engine(engine)(**args)
    assert "\n" not in str(err.value)
