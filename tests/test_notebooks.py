"""The notebooks run, in short mode, from a clean kernel, against the installed package.

Short mode (``FOLDOPT_NOTEBOOK_MODE=short``) is documented in each notebook's first cell: the
same steps on smaller cloths and coarser grids. The notebooks are kept with their outputs
stripped; :func:`test_outputs_are_stripped` holds that.
"""

from __future__ import annotations

import os
from pathlib import Path

import nbformat
import pytest

NOTEBOOKS = sorted((Path(__file__).resolve().parent.parent / "notebooks").glob("*.ipynb"))


def test_there_are_three_notebooks():
    assert [p.name for p in NOTEBOOKS] == [
        "01_paper_reproduction.ipynb",
        "02_lambda_tuning.ipynb",
        "03_where_the_model_holds.ipynb",
    ]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_outputs_are_stripped(path):
    nb = nbformat.read(path, as_version=4)
    for cell in nb.cells:
        if cell.cell_type == "code":
            assert cell.outputs == [] and cell.execution_count is None, path.name


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs_in_short_mode(path, tmp_path, monkeypatch):
    from nbclient import NotebookClient

    monkeypatch.setenv("FOLDOPT_NOTEBOOK_MODE", "short")
    monkeypatch.setenv("FOLDOPT_FIGURES", str(tmp_path))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = nbformat.read(path, as_version=4)
    client = NotebookClient(
        nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(path.parent)}}
    )
    client.execute()  # raises CellExecutionError, naming the cell, if any cell fails
    assert list(tmp_path.glob("*.png")), "the notebook saves its figure"
    assert os.environ["FOLDOPT_NOTEBOOK_MODE"] == "short"
