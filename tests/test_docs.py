"""The documentation site: its generated reference pages are the code's, and it builds strictly.

``mkdocs build --strict`` fails on a broken link or anchor, a missing snippet or an API
reference mkdocstrings cannot resolve, so a page that drifts from the code fails here.
"""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

from foldopt.problem import schema_text

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"


def _gen_reference():
    spec = importlib.util.spec_from_file_location("gen_reference", DOCS / "gen_reference.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_problem_reference_is_the_schema():
    page = (DOCS / "reference" / "problem.md").read_text()
    start, end = "<!-- schema:start -->\n", "\n<!-- schema:end -->"
    block = page[page.index(start) + len(start) : page.index(end)]
    assert block == schema_text().rstrip()


def test_reference_pages_are_what_the_script_generates():
    gen = _gen_reference()
    stale = [page for page, text in gen.generate().items() if (DOCS / page).read_text() != text]
    assert not stale, f"run `make docs-ref`: {stale} differ from what docs/gen_reference.py writes"


def test_cli_reference_has_every_subcommand():
    from foldopt.cli import COMMANDS

    page = (DOCS / "reference" / "cli.md").read_text()
    for name, *_ in COMMANDS:
        assert f"## `foldopt {name}`" in page
        assert f"usage: foldopt {name} " in page


def test_readme_links_into_the_docs_exist():
    readme = (ROOT / "README.md").read_text()
    links = re.findall(r"\]\(((?:docs|problems)/[^)#\s]+)", readme)
    assert links
    for link in links:
        assert (ROOT / link).exists(), link


def test_site_builds_strictly(tmp_path):
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    command = [sys.executable, "-m", "mkdocs", "build", "--strict", "-q", "-d", str(tmp_path)]
    result = subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr
    assert (tmp_path / "index.html").exists()
    assert (tmp_path / "figures" / "01_paper_vs_optimize.png").exists()
    api = (tmp_path / "api" / "index.html").read_text()
    assert "PhysicsExecutor" in api and "load_problem" in api
