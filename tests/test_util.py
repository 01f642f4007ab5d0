"""The one atomic writer (foldopt.util.atomic_write) and what is built on it."""

from __future__ import annotations

import os

import numpy as np
import pytest

from foldopt.util import atomic_write, atomic_write_text, write_json, write_npz


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "sub" / "a.txt"
    atomic_write_text(path, "old\n")
    assert path.read_text() == "old\n"
    mask = os.umask(0)
    os.umask(mask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~mask  # what open() would give

    def fails(f):
        f.write(b"half")
        raise RuntimeError("stop")

    with pytest.raises(RuntimeError, match="stop"):
        atomic_write(path, fails)
    assert path.read_text() == "old\n"
    assert [p.name for p in path.parent.iterdir()] == ["a.txt"]


def test_npz_json_and_figures_go_through_it(tmp_path):
    from foldopt import plots

    write_npz(tmp_path / "arrays", a=np.arange(3))  # no ".npz" appended to the name
    with np.load(tmp_path / "arrays") as f:
        np.testing.assert_array_equal(f["a"], np.arange(3))
    write_json(tmp_path / "x.json", {"v": np.float64(1.5), "a": np.arange(2)})
    assert (tmp_path / "x.json").read_text() == '{\n  "v": 1.5,\n  "a": [\n    0,\n    1\n  ]\n}\n'
    for name, magic in (("f.png", b"\x89PNG"), ("f.svg", b"<?xml"), ("f.pdf", b"%PDF")):
        fig = plots.pyplot().figure()
        plots.save_figure(fig, tmp_path / name)  # the format from the suffix
        assert (tmp_path / name).read_bytes().startswith(magic)
    assert not plots.pyplot().get_fignums()  # closed
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "arrays",
        "f.pdf",
        "f.png",
        "f.svg",
        "x.json",
    ]
