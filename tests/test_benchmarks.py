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


def test_fold_seeds_sets_the_seed_in_search_and_only_there():
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib

    seeds = _load("fold_seeds")
    text = (BENCHMARKS.parent / "problems" / "fold_batch.toml").read_text()
    given, changed = tomllib.loads(text), tomllib.loads(seeds.with_seed(text, 4))
    assert changed["search"]["seed"] == 4

    def but_seed(table):
        return {k: v for k, v in table.items() if k != "seed"}

    assert but_seed(changed["search"]) == but_seed(given["search"])
    assert but_seed(changed) | {"search": 0} == but_seed(given) | {"search": 0}
    bare = tomllib.loads(seeds.with_seed("[cloth]\nrows = 3\n", 2))
    assert bare == {"cloth": {"rows": 3}, "search": {"seed": 2}}
    record = {"successes": 3, "trials": 4, "success_rate": 0.75, "interval": [0.3, 0.95]}
    assert seeds.rate(record) == "3/4 = 75 % (30-95 %)" and seeds.rate(None) == "n/a"


def test_fold_seeds_draws_only_the_factors_named():
    from foldopt import problem_from_string
    from foldopt.foldsearch.perturb import FACTORS, Perturbation, sample_perturbations

    seeds = _load("fold_seeds")
    text = (BENCHMARKS.parent / "problems" / "fold_batch.toml").read_text()
    text = seeds.with_keys(text, "search", {"robust": "32", "population": "12"})
    problem = problem_from_string(seeds.with_factors(text, ["swing"]))
    assert (problem.search.robust, problem.search.population) == (32, 12)
    draws = sample_perturbations(50, 7, ranges=problem.perturb.ranges)
    nominal = Perturbation()
    for d in draws:  # everything but the swing as the nominal cloth and motion
        assert d.swing_m != 0 and abs(d.swing_m) <= 0.01
        assert (d.mass, d.membrane, d.bending, d.drag, d.late_s) == (
            nominal.mass,
            nominal.membrane,
            nominal.bending,
            nominal.drag,
            nominal.late_s,
        )
    rest = [f for f in FACTORS if f != "swing"]
    problem = problem_from_string(seeds.with_factors(text, rest))
    assert problem.perturb.ranges["swing"] == (0.0, 0.0)
    assert all(problem.perturb.ranges[f] == (0.8, 1.2) for f in ["mass"])
    # a [perturb] section of the file keeps its other lines, the named factors' ranges stay
    own = seeds.with_keys(text, "perturb", {"mass": "[0.9, 1.1]"})
    ranges = problem_from_string(seeds.with_factors(own, ["mass"])).perturb.ranges
    assert ranges["mass"] == (0.9, 1.1) and ranges["membrane"] == (1.0, 1.0)


def test_python_m_foldopt_is_the_command():
    import subprocess
    import sys

    from foldopt import __version__

    done = subprocess.run(
        [sys.executable, "-m", "foldopt", "--version"], capture_output=True, text=True
    )
    assert done.returncode == 0 and __version__ in done.stdout
