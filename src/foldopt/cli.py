"""The ``foldopt`` command: a thin layer over the Python API.

Every :class:`~foldopt.errors.FoldoptError` becomes one line on stderr and exit status 1;
warnings are printed as one line each. Outputs are staged and moved into place only when a
command succeeds, so a failure leaves nothing half-written.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

from . import __version__
from .errors import FoldoptError
from .execution.jobs import DEFAULT_PERTURB_M
from .identify.physics.parameters import DEFAULT_BUDGET, DEFAULT_FIT, KEYS
from .refine.check import CHECK_RUNS
from .refine.settings import ENSEMBLE, LAWS, SENSITIVITIES, RefineSettings


def _cmd_simulate(args) -> None:
    from . import api

    result = api.simulate_to_folder(
        args.problem, args.trajectory, Path(args.out), fold=not args.no_fold
    )
    print(f"wrote {args.out}/cloth.npz and side_view.png ({len(result.t)} samples)")


def _cmd_solve(args) -> None:
    from . import api

    plan = api.solve_to_folder(args.problem, Path(args.out), method=args.method)
    lim = (
        "limits met"
        if plan.limits.ok
        else (
            f"LIMITS BROKEN (speed x{plan.limits.max_speed_ratio:.2f}, "
            f"acceleration x{plan.limits.max_accel_ratio:.2f})"
        )
    )
    print(
        f"{plan.method}: {plan.status}; profile error at the stop {plan.error.rms_m * 1e3:.3f} "
        f"mm RMS, {plan.error.max_m * 1e3:.3f} mm max; T = {plan.duration_s:.3f} s; {lim}; "
        f"wrote {args.out}/"
    )


def _cmd_fit_lambda(args) -> None:
    from . import api

    fit = api.fit_lambda_to_folder(
        args.data,
        args.problem,
        Path(args.out),
        window=tuple(args.window) if args.window else None,
        fit_sag=args.fit_sag,
    )
    lo, hi = fit.lam_interval
    sag = "" if fit.sag is None else f", sag {fit.sag:.3f}"
    print(
        f"lambda = {fit.lam:.4f} s/m (95 % [{lo:.4f}, {hi:.4f}]){sag}; RMS {fit.rms_m * 1e3:.2f}"
        f" mm over {fit.markers_used} markers; {fit.samples_skipped} samples skipped; wrote "
        f"{args.out}/lambda.json, lambda_fit.png"
    )


def _runner(args):
    """Where the command's physics runs go: ``--workers`` / ``--scheduler``."""
    from .execution import Runner

    return Runner(workers=args.workers, scheduler=args.scheduler)


def _cmd_fit_physics(args) -> None:
    from . import api

    fit = api.fit_physics_to_folder(
        args.data,
        args.problem,
        Path(args.out),
        fit=tuple(args.fit.split(",")) if args.fit else None,
        budget=args.budget,
        runner=_runner(args),
        progress=not args.quiet,
    )
    for k in fit.keys:
        lo, hi = fit.intervals[k]
        flag = "" if fit.identified[k] else "  NOT IDENTIFIED by these data (keep your own value)"
        print(f"{k} = {fit.values[k]:.4g} (95 % [{lo:.4g}, {hi:.4g}]){flag}")
    rms = ", ".join(
        f"{a * 1e3:.2f} -> {b * 1e3:.2f} mm"
        for a, b in zip(fit.rms_before_m, fit.rms_after_m, strict=True)
    )
    print(f"RMS per trial {rms}; {fit.runs_used} runs; wrote {args.out}/physics.json, .png")


def _cmd_verify(args) -> None:
    from . import api

    v = api.verify_folder(
        Path(args.plan),
        args.problem,
        args.export_markers,
        progress=not args.quiet,
        ensemble=args.ensemble,
        runner=_runner(args),
    )
    print(v.table())
    print(
        f"physics {v.physics.wall_time_s:.1f} s ({v.physics.engine}); wrote "
        f"{args.plan}/verify.json, verify.png"
        + (f", {args.export_markers}" if args.export_markers else "")
    )
    if args.ensemble:  # the ensemble section just written
        from .execution.ensemble import summary_line

        print(summary_line(json.loads((Path(args.plan) / "verify.json").read_text())["ensemble"]))


def _cmd_refine(args) -> None:
    from . import api

    if (Path(args.plan) / "fold.json").exists():
        _learn_fold(args)
        return
    r = api.refine_to_folder(
        Path(args.plan),
        iterations=args.iterations,
        tol_m=args.tol * 1e-3,
        markers=Path(args.markers) if args.markers else None,
        law=args.law,
        gain=args.gain,
        problem_path=args.problem,
        progress=not args.quiet,
        check=args.check,
        ensemble=args.ensemble,
        sensitivity=args.sensitivity,
    )
    first, best = r.iterations[0], r.best
    if args.markers:
        nxt = "next plan written" if r.stop_reason == "next plan written" else r.stop_reason
        print(
            f"trial {len(r.iterations) - 1}: {1e3 * r.iterations[-1].rms_m:.1f} mm RMS at the "
            f"stop; best {1e3 * best.rms_m:.1f} mm (iteration {best.index}); {nxt}; wrote "
            f"{args.plan}/"
        )
        return
    mean = ""
    if best.measured.members > 1:
        mean = (
            f" (the mean of {best.measured.members} members, spread "
            f"{1e3 * best.measured.spread_m:.1f} mm)"
        )
    print(
        f"refine ({r.law}): {1e3 * first.rms_m:.1f} -> {1e3 * best.rms_m:.1f} mm RMS at the stop"
        f"{mean} in {len(r.iterations)} executions (best: {best.index}, {r.stop_reason}); "
        f"limits met; wrote {args.plan}/"
    )
    if r.check is not None:
        print(r.check.line())


def _engine_words(engine: dict | None) -> str:
    """`` on the batch engine (10 x 10, float32)``, `` on the mujoco engine (10 x 10, 0.5 ms
    step)``: where a success rate was measured (its ``fold.json`` record's ``engine``)."""
    if not engine or "grid" not in engine:
        return ""
    grid = " x ".join(map(str, engine["grid"]))
    if "precision" in engine:  # the batch engine: its substeps converged, not the step
        return f" on the {engine['name']} engine ({grid}, {engine['precision']})"
    return f" on the {engine['name']} engine ({grid}, {1e3 * engine['timestep_s']:g} ms step)"


def _learn_fold(args) -> None:
    """``refine`` on a fold folder: one update of the learning loop from a trial."""
    from . import api
    from .errors import ProblemError

    if not args.markers:
        raise ProblemError(
            f"{args.plan}: a fold folder learns from real trials: give --markers TRIAL.csv "
            "(a recording of its trajectory.csv, through the fold phase)"
        )
    plan_only = {
        "--problem": args.problem is not None,
        "--law": args.law != RefineSettings.law,
        "--gain": args.gain != RefineSettings.gain,
        "--iterations": args.iterations != RefineSettings.iterations,
        "--tol": args.tol != 1e3 * RefineSettings.tol_m,
        "--check": args.check is not None,
        "--ensemble": args.ensemble is not None,
        "--sensitivity": args.sensitivity is not None,
    }
    given = [name for name, set_ in plan_only.items() if set_]
    if given:
        raise ProblemError(
            f"{args.plan}: {', '.join(given)} refine(s) a plan folder; a fold folder learns "
            "with its own problem.toml and takes only --markers (and -q)"
        )
    u = api.learn_fold_folder(Path(args.plan), Path(args.markers), progress=not args.quiet)
    e, cur, best = u.entry, u.current, u.best
    new = "none" if best is None else f"{100 * best['success_rate']:.0f} %"
    print(
        f"trial {e['index']}: closest {1e3 * e['closest_m']:.1f} mm at {e['speed_mps']:.2f} m/s, "
        f"{'graspable' if e['graspable'] else 'not graspable'}; calibrated "
        + ", ".join(f"{k} {v:.4g}" for k, v in e["physics"].items())
        + f"; on that cloth the trial's motion {100 * cur['success_rate']:.0f} %, the search's "
        f"best {new}: {'kept the motion' if u.kept else 'a new motion'} "
        f"({u.wall_time_s:.0f} s); wrote {args.plan}/"
    )


def _cmd_fold(args) -> None:
    from . import api

    out = api.fold_to_folder(
        args.problem,
        Path(args.out),
        budget=args.budget,
        runner=_runner(args),
        resume=args.resume,
        progress=not args.quiet,
        start=args.start,
    )
    best = out.best.capture
    verdict = "graspable fold" if out.found else "NO graspable fold"
    rate = "".join(
        f"; {what} {r['successes']}/{r['trials']} (95 % interval "
        f"{100 * r['interval'][0]:.0f}-{100 * r['interval'][1]:.0f} %) {where}"
        f"{_engine_words(r.get('engine'))}"
        for what, where, r in (
            ("success", "under the perturbation set", out.robustness),
            ("cross-check", "of the same draws", out.cross_check),
        )
        if r.get("trials")
    )
    print(
        f"fold: {verdict}: free edge within {1e3 * best['closest_m']:.1f} mm of the grasp line "
        f"at {best['speed_mps']:.2f} m/s, dwell {1e3 * best['dwell_s']:.0f} ms{rate}; "
        f"{out.runs_this_call} physics runs in {out.wall_time_s:.0f} s"
        f"{'' if out.runs_this_call == out.history.runs else f' ({out.history.runs} in all)'}; "
        f"wrote {args.out}/"
    )


def _cmd_export(args) -> None:
    from . import api

    path = api.export_folder(Path(args.plan), args.format, Path(args.out))
    print(f"wrote {path} ({args.format}: {api.EXPORT_TEXT[args.format]})")


def _cmd_schema(args) -> None:
    from .problem import schema_text

    print(schema_text())


def _count(text: str) -> int:
    """An integer >= 0 (argparse type)."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {text!r}")
    return value


def _check_count(text: str) -> int:
    """0, or a number of re-runs :func:`~foldopt.refine.check_runs` accepts (argparse type of
    ``refine --check``)."""
    from .refine import check_runs

    try:
        value = int(text)
        if value != 0:
            check_runs(value)
    except (ValueError, FoldoptError):
        raise argparse.ArgumentTypeError(f"must be 0 or an integer >= 2, got {text!r}") from None
    return value


def _arg(*flags: str, **options) -> tuple[tuple[str, ...], dict]:
    """One argument of a subcommand: ``add_argument``'s flags and options."""
    return flags, options


class _OneOf(tuple):
    """Arguments of which a command line may give one at most (a mutually exclusive group)."""


def _one_of(*arguments) -> _OneOf:
    """The arguments (:func:`_arg`) of a mutually exclusive group."""
    return _OneOf(arguments)


_OUT = _arg("-o", "--out", required=True, help="output folder")
_QUIET = _arg("-q", "--quiet", action="store_true", help="no progress bar")
_WHERE = _one_of(
    _arg("--workers", type=_count, metavar="N", help="local workers (0: serial)"),
    _arg("--scheduler", metavar="ADDR", help="a Dask scheduler's address"),
)

#: The subcommands, in the order ``foldopt --help`` lists them: name, help, handler, and its
#: arguments in order (:func:`_arg`, :func:`_one_of`).
COMMANDS = (
    (
        "simulate",
        "the model's cloth for a given joint trajectory",
        _cmd_simulate,
        (
            _arg("problem", help="problem file (TOML)"),
            _arg("--trajectory", required=True, help="trajectory CSV"),
            _OUT,
            _arg("--no-fold", action="store_true", help="stop at the end of the motion"),
        ),
    ),
    (
        "solve",
        "plan a trajectory that shapes the cloth into the target",
        _cmd_solve,
        (
            _arg("problem", help="problem file (TOML)"),
            _OUT,
            _arg("--method", choices=["optimize", "paper"], help="override [solver] method"),
        ),
    ),
    (
        "fit-lambda",
        "identify lambda from recorded marker data",
        _cmd_fit_lambda,
        (
            _arg("data", help="marker CSV: t,i,j,x,y,z (s, grid indices from 1, m)"),
            _arg("--problem", required=True, help="problem file: rows, cols, link"),
            _OUT,
            _arg(
                "--window",
                nargs=2,
                type=float,
                metavar=("T0", "T1"),
                help="fit over [T0, T1] (s, the file's times); default: while the hands move",
            ),
            _arg("--fit-sag", action="store_true", help="fit the gravity gain kappa too"),
        ),
    ),
    (
        "fit-physics",
        "calibrate [physics] on recorded marker data",
        _cmd_fit_physics,
        (
            _arg("data", nargs="+", help="marker CSV(s): t,i,j,x,y,z, as for fit-lambda"),
            _arg("--problem", required=True, help="problem file: cloth, [physics] start"),
            _OUT,
            _arg(
                "--fit",
                metavar="KEYS",
                help=f"comma-separated [physics] keys (default {','.join(DEFAULT_FIT)}; "
                f"also {', '.join(k for k in KEYS if k not in DEFAULT_FIT)})",
            ),
            _arg(
                "--budget",
                type=_count,
                metavar="RUNS",
                help=f"most physics runs ({DEFAULT_BUDGET})",
            ),
            _WHERE,
            _QUIET,
        ),
    ),
    (
        "verify",
        "run a plan on an independent cloth physics (MuJoCo)",
        _cmd_verify,
        (
            _arg("plan", help="plan folder (with trajectory.csv, plan.json)"),
            _arg("--problem", help="problem file (default: the one plan.json names)"),
            _arg(
                "--export-markers",
                metavar="DATA.csv",
                help="also write the physics run in fit-lambda's marker format",
            ),
            _QUIET,
            _arg(
                "--ensemble",
                type=_count,
                default=0,
                metavar="N",
                help=f"also run N copies from perturbed settled states ({DEFAULT_PERTURB_M:g} m "
                "RMS): fold figures as median and range in verify.json's ensemble section",
            ),
            _one_of(
                _arg(
                    "--workers",
                    type=_count,
                    metavar="N",
                    help="ensemble: local worker processes (0: serial)",
                ),
                _arg("--scheduler", metavar="ADDR", help="ensemble: a Dask scheduler's address"),
            ),
        ),
    ),
    (
        "refine",
        "learn from the executed cloth: physics, or a trial",
        _cmd_refine,
        (
            _arg(
                "plan",
                help="plan folder (from foldopt solve; the refined plan replaces it), or a fold "
                "folder (from foldopt fold; with --markers: calibrate on its trials and search "
                "again)",
            ),
            _arg(
                "--iterations",
                type=int,
                default=RefineSettings.iterations,
                help=f"most executions (default {RefineSettings.iterations})",
            ),
            _arg(
                "--tol",
                type=float,
                default=1e3 * RefineSettings.tol_m,
                help="stop within this RMS of the target "
                f"(mm, default {1e3 * RefineSettings.tol_m:g})",
            ),
            _arg(
                "--markers",
                metavar="DATA.csv",
                help="a recorded execution of the folder's plan: one update, the next plan written",
            ),
            _arg(
                "--law",
                choices=[RefineSettings.law, *(law for law in LAWS if law != RefineSettings.law)],
                default=RefineSettings.law,
                help=f"update law (default {RefineSettings.law}; surrogate: through a cheaper "
                "physics cloth's sensitivity)",
            ),
            _arg(
                "--gain",
                type=float,
                default=RefineSettings.gain,
                help=f"learning gain (default {RefineSettings.gain:g})",
            ),
            _arg(
                "--check",
                type=_check_count,
                metavar="N",
                help="re-run the refined plan N times from perturbed starts, its figure's spread "
                f"(default {CHECK_RUNS}; 0: no check; the physics only)",
            ),
            _arg(
                "--ensemble",
                type=_count,
                metavar="K",
                help="each execution K runs from perturbed settled states "
                f"({DEFAULT_PERTURB_M:g} m RMS): the loop measures their mean (default "
                f"{ENSEMBLE} on the physics; a recorded trial is one)",
            ),
            _arg(
                "--sensitivity",
                choices=SENSITIVITIES,
                default=None,
                help="the surrogate law's sensitivity: surrogate (a cheaper physics cloth, the "
                "default) or physics (finite differences of the executed physics, as an "
                "ensemble of --ensemble members); with --markers, default the history's",
            ),
            _arg("--problem", help="problem file (default: the one plan.json names)"),
            _QUIET,
        ),
    ),
    (
        "fold",
        "search for a graspable fold with the physics in the loop",
        _cmd_fold,
        (
            _arg("problem", help='problem file with [fold] goal = "capture"'),
            _OUT,
            _arg(
                "--budget",
                type=_count,
                metavar="RUNS",
                help="physics runs of the search ([search] budget)",
            ),
            _WHERE,
            _arg("--resume", action="store_true", help="continue from OUT/evaluations.jsonl"),
            _arg(
                "--start",
                metavar="FOLD_DIR",
                help="start from an earlier fold's best motion (its folder or fold.json)",
            ),
            _QUIET,
        ),
    ),
    (
        "export",
        "write a plan's trajectory for a robot's controller (ROS 2 goal, rosbag2, CSV)",
        _cmd_export,
        (
            _arg("plan", help="plan folder (with trajectory.csv)"),
            _arg(
                "--format",
                required=True,
                choices=["ros2", "bag", "csv"],
                help="ros2: a FollowJointTrajectory goal (YAML); bag: a rosbag2 folder with one "
                "JointTrajectory; csv: positions, velocities, accelerations",
            ),
            _arg("-o", "--out", required=True, help="output file (a folder for bag)"),
        ),
    ),
    ("schema", "print the problem-file schema", _cmd_schema, ()),
)


class _Parser(argparse.ArgumentParser):
    """argparse, its errors one line (the command, the problem, where to read on) and exit 2."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _parser() -> argparse.ArgumentParser:
    """The ``foldopt`` parser: its subcommands from :data:`COMMANDS`."""
    p = _Parser(
        prog="foldopt",
        description="Trajectory optimisation for dynamic"
        " cloth folding with two high-speed hands on two sliders.",
    )
    p.add_argument("--version", action="version", version=f"foldopt {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    for name, help_text, func, arguments in COMMANDS:
        s = sub.add_parser(name, help=help_text)
        for argument in arguments:
            if isinstance(argument, _OneOf):
                group = s.add_mutually_exclusive_group()
                for flags, options in argument:
                    group.add_argument(*flags, **options)
            else:
                flags, options = argument
                s.add_argument(*flags, **options)
        s.set_defaults(func=func)
    return p


def _warn_line(message, category, filename, lineno, file=None, line=None):
    print(f"foldopt: warning: {message}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit status."""
    parser = _parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    warnings.showwarning = _warn_line
    try:
        args.func(args)
    except FoldoptError as exc:
        print(f"foldopt: error: {exc}", file=sys.stderr)
        return 1
    except BrokenPipeError:  # output piped into `head` and closed: not an error of ours
        return 0
    except OSError as exc:
        print(f"foldopt: error: {exc.filename or ''}: {exc.strerror or exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("foldopt: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a bug of ours: still one line, and outputs were staged
        print(
            f"foldopt: internal error: {type(exc).__name__}: {exc} (please report it)",
            file=sys.stderr,
        )
        return 2
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
