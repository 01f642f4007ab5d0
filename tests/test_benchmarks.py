"""The scripts in ``benchmarks/``: they find what they run on, and the size check counts."""

from __future__ import annotations

import importlib.util
from pathlib import Path

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def _load(name: str):
    spec = importlib.util.spec_from_file_location(f"benchmarks_{name}", BENCHMARKS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_bench_finds_its_problems():
    from foldopt import problem_from_string

    bench = _load("bench")
    problem = problem_from_string(bench._paper_fold_text())
    assert (problem.cloth.rows, problem.cloth.cols) == (20, 20)
    assert set(bench.BENCHES) >= {"forward", "solve", "physics", "refine", "fold"}


def test_sizes_reports_what_is_over_a_limit(tmp_path, capsys):
    sizes = _load("sizes")
    body = "\n".join(f"    x = {k}" for k in range(9))
    (tmp_path / "m.py").write_text(f"def short():\n    pass\n\n\ndef long():\n{body}\n")
    assert sizes.main([str(tmp_path), "--max-function", "10"]) == 0  # long() is 10 lines
    assert "longest" in capsys.readouterr().out
    assert sizes.main([str(tmp_path), "--max-function", "9", "--max-module", "13"]) == 1
    out = capsys.readouterr().out.splitlines()
    assert out == [
        f"{tmp_path / 'm.py'}: module 14 lines (> 13)",
        f"{tmp_path / 'm.py'}:5: long 10 lines (> 9)",
    ]
