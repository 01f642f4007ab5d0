"""Problem files: the one schema, its validation, and the :class:`Problem` they become.

A problem file is TOML. Every section and key foldopt knows is declared once, in
:data:`SCHEMA`, with its type, default, range and meaning; ``foldopt schema`` prints it, and
the docs' problem-file reference is made from it. An unknown section or key, a wrong type, or a
value out of range is a :class:`~foldopt.errors.ProblemError` whose one-line message names the
file and the key.

- :mod:`~foldopt.problem.schema`: :data:`SCHEMA` (:class:`Key`), :func:`validate`,
  :func:`schema_text`.
- :mod:`~foldopt.problem.settings`: the typed settings of the sections (:class:`SolverSettings`,
  :class:`FoldSettings`, :class:`SearchSettings`, :class:`Motion`, :func:`section_settings`).
- :mod:`~foldopt.problem.loading`: :class:`Problem`, :func:`load_problem`,
  :func:`problem_from_string`.
"""

from .loading import Problem, load_problem, problem_from_string
from .perturb import PerturbSettings
from .schema import REQUIRED, SCHEMA, Key, schema_text, validate
from .settings import FoldSettings, Motion, SearchSettings, SolverSettings, section_settings

__all__ = [
    "REQUIRED",
    "SCHEMA",
    "FoldSettings",
    "Key",
    "Motion",
    "Problem",
    "PerturbSettings",
    "SearchSettings",
    "SolverSettings",
    "load_problem",
    "problem_from_string",
    "schema_text",
    "section_settings",
    "validate",
]
