"""The notebooks run, in short mode, from a clean kernel, against the installed package.

Short mode (``FOLDOPT_NOTEBOOK_MODE=short``) is documented in each notebook's first cell: the
same steps on smaller cloths and coarser grids. The notebooks are kept with their outputs
stripped; :func:`test_outputs_are_stripped` holds that.
"""

from __future__ import annotations

from pathlib import Path

import nbformat
import pytest

NOTEBOOKS = sorted((Path(__file__).resolve().parent.parent / "notebooks").glob("*.ipynb"))
#: The figures each notebook states it writes (docs/notebooks.md shows them).
FIGURES = {
    "01_paper_reproduction": {"01_paper_snapshots.png", "01_paper_vs_optimize.png"},
    "02_lambda_tuning": {"02_lambda_sensitivity.png"},
    "03_where_the_model_holds": {"03_model_vs_physics.png"},
    "04_refine": {"04_refine_laws.png", "04_refine_profiles.png", "04_refine_perturbed.png"},
    "05_fold_in_physics": {
        "05_fold_search.png",
        "05_fold_views.png",
        "05_fold_sequence.png",
        "05_fold_robustness.png",
    },
    "06_sim_to_real": {
        "06_sim_to_real_fit.png",
        "06_sim_to_real_fold.png",
        "06_sim_to_real_learn.png",
        "06_sim_to_real_learn_hidden.png",
    },
}


def test_the_notebooks_are_the_listed_ones():
    assert [p.name for p in NOTEBOOKS] == [
        "01_paper_reproduction.ipynb",
        "02_lambda_tuning.ipynb",
        "03_where_the_model_holds.ipynb",
        "04_refine.ipynb",
        "05_fold_in_physics.ipynb",
        "06_sim_to_real.ipynb",
    ]
    assert set(FIGURES) == {p.stem for p in NOTEBOOKS}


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
    # the kernel saw short mode: the first code cell prints the mode it runs in
    first = next(c for c in nb.cells if c.cell_type == "code")
    printed = "".join(o.get("text", "") for o in first.outputs if o.output_type == "stream")
    assert "mode: short" in printed
    assert {p.name for p in tmp_path.glob("*.png")} == FIGURES[path.stem]
