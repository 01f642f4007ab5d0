"""Report modules and functions that are longer than the agreed limits.

A module counts its lines; a function (or method) counts ``end_lineno - lineno + 1``
from the ast, its docstring included. Prints every module and every function over
a limit, with its line count, and exits 1 if there is any; else one line with the largest
module and the longest function.

    python benchmarks/sizes.py [FOLDER] [--max-module 600] [--max-function 80]
"""

from __future__ import annotations

import argparse
import ast
import sys
from pathlib import Path

DEFAULT_FOLDER = Path(__file__).resolve().parent.parent / "src" / "foldopt"


def _functions(tree: ast.AST, prefix: str = ""):
    """Yield (qualified name, line, length) for every function, nested ones included."""
    for node in ast.iter_child_nodes(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            name = f"{prefix}{node.name}"
            yield name, node.lineno, node.end_lineno - node.lineno + 1
            yield from _functions(node, f"{name}.")
        elif isinstance(node, ast.ClassDef):
            yield from _functions(node, f"{prefix}{node.name}.")
        else:
            yield from _functions(node, prefix)


def _shown(path: Path) -> Path:
    """``path`` relative to the working folder where it lies under it."""
    try:
        return path.resolve().relative_to(Path.cwd())
    except ValueError:
        return path


def sizes(folder: Path) -> tuple[list[tuple[int, str]], list[tuple[int, str]]]:
    """Every module's line count and every function's, each with where it is."""
    modules, functions = [], []
    for path in sorted(folder.rglob("*.py")):
        text = path.read_text(encoding="utf-8")
        shown = _shown(path)
        modules.append((len(text.splitlines()), f"{shown}"))
        for name, line, length in _functions(ast.parse(text, filename=str(path))):
            functions.append((length, f"{shown}:{line}: {name}"))
    return modules, functions


def oversized(folder: Path, max_module: int, max_function: int) -> list[str]:
    """The lines to print: one per module or function over its limit."""
    modules, functions = sizes(folder)
    found = [
        f"{where}: module {n} lines (> {max_module})" for n, where in modules if n > max_module
    ]
    found += [f"{where} {n} lines (> {max_function})" for n, where in functions if n > max_function]
    return found


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", nargs="?", type=Path, default=DEFAULT_FOLDER)
    parser.add_argument("--max-module", type=int, default=600, help="lines per module")
    parser.add_argument("--max-function", type=int, default=80, help="lines per function")
    args = parser.parse_args(argv)
    if not args.folder.is_dir():
        parser.error(f"not a folder: {args.folder}")
    found = oversized(args.folder, args.max_module, args.max_function)
    for line in found:
        print(line)
    if not found:
        modules, functions = sizes(args.folder)
        (m, module), (f, function) = max(modules), max(functions)
        print(
            f"{len(modules)} modules within {args.max_module} lines (largest {module}, {m}), "
            f"{len(functions)} functions within {args.max_function} (longest {function}, {f})"
        )
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main())
