"""Run every notebook in full mode (``make notebooks``): figures into ``docs/figures/``.

The notebooks themselves stay stripped of outputs; the figures they save are what
``docs/notebooks.md`` shows. ``FOLDOPT_NOTEBOOK_MODE=short`` runs the short mode the test suite
uses. Arguments choose notebooks by the start of their names (``python notebooks/run_all.py 05
06``).
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import nbformat
from nbclient import NotebookClient

HERE = Path(__file__).resolve().parent


def main() -> int:
    os.environ.setdefault("FOLDOPT_FIGURES", str(HERE.parent / "docs" / "figures"))
    os.environ.setdefault("MPLBACKEND", "Agg")
    chosen = sys.argv[1:]
    paths = sorted(HERE.glob("*.ipynb"))
    if chosen:
        paths = [p for p in paths if any(p.name.startswith(c) for c in chosen)]
        if not paths:
            print(f"run_all: no notebook starts with {' or '.join(chosen)}", file=sys.stderr)
            return 2
    for path in paths:
        t0 = time.perf_counter()
        nb = nbformat.read(path, as_version=4)
        NotebookClient(nb, timeout=3600, kernel_name="python3",
                       resources={"metadata": {"path": str(HERE)}}).execute()
        print(f"{path.name}: ran in {time.perf_counter() - t0:.0f} s", flush=True)
        # the printed results of each notebook, for the record
        for cell in nb.cells:
            for out in cell.get("outputs", []):
                if out.get("name") == "stdout":
                    print("  " + out["text"].rstrip().replace("\n", "\n  "))
    return 0


if __name__ == "__main__":
    sys.exit(main())
