"""Command-line interface ``pmpc-edu`` (console script registered in ``pyproject.toml``).

Commands::

    pmpc-edu scenario list              names of the packaged scenarios
    pmpc-edu scenario show NAME|PATH    every value with its unit, source and note
    pmpc-edu simulate --json OUT ...    one closed loop, its metrics as JSON (with ``meta``)
    pmpc-edu reproduce --out DIR ...    both controllers, Figs. 4-11, results.json/.md
    pmpc-edu student-copy --out DIR     the lessons without solutions, for students
    pmpc-edu animate --out FILE.gif     the receding horizon of one run, animated
    pmpc-edu docs --out DIR             the course site (notes, executed lessons, API), offline

Each command is one pair: ``_add_<cmd>_parser(subparsers)`` registers its arguments and sets
``func=_cmd_<cmd>``; ``_cmd_<cmd>(args) -> int`` runs it. To add a command (``simulate``,
``reproduce``, ``montecarlo``, ``bench``), write the pair and append the adder to ``_COMMANDS``.
A :class:`ValueError` raised by a command is printed as one line on stderr with exit code 2;
every command checks all of its arguments, magnitudes and output paths before it starts working.
Any other exception is printed as one line plus the path of a log file holding the traceback
(``--debug`` prints the traceback instead), exit code 1.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
import traceback
import warnings

from . import __version__
from .validation import float_arg, int_arg

__all__ = ["main", "build_parser"]

#: Exit code for bad input (unknown scenario, malformed file), as argparse uses for bad usage.
EXIT_USAGE = 2
#: Exit code for an unexpected error (traceback in the log file).
EXIT_ERROR = 1
#: Exit code after Ctrl-C (128 + SIGINT).
EXIT_INTERRUPTED = 130


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors: ``pmpc-edu: error: argument --seed: ...``."""

    def error(self, message):
        self.exit(EXIT_USAGE, f"pmpc-edu: error: {message} (usage: {self.prog} --help)\n")


def _add_scenario_parser(subparsers) -> None:
    p = subparsers.add_parser("scenario", help="list or show scenario files")
    sub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    sub.add_parser("list", help="names of the packaged scenarios")
    show = sub.add_parser("show", help="table of every value with unit, source and note")
    show.add_argument("scenario", metavar="NAME|PATH", help="packaged name or path to a .toml")
    p.set_defaults(func=_cmd_scenario)


def _cmd_scenario(args) -> int:
    from . import scenarios

    if args.action == "list":
        for name in scenarios.available():
            print(name)
        return 0
    print(scenarios.table(scenarios.load(args.scenario)))
    return 0


def _add_simulate_parser(subparsers) -> None:
    from .compiled import KERNELS
    from .mpc.backends import BACKENDS
    from .mpc.formulation import OBSTACLE_FORMS, VO_SIDE_RULES

    p = subparsers.add_parser("simulate", help="one closed loop; metrics as JSON")
    p.add_argument(
        "--scenario",
        default="paper",
        metavar="NAME|PATH",
        help="packaged name or path to a .toml (default: paper)",
    )
    p.add_argument(
        "--controller", default="probabilistic", choices=("probabilistic", "traditional")
    )
    p.add_argument(
        "--tightening",
        default="cantelli",
        metavar="NAME",
        help="cantelli (default), gaussian, vp or none; ignored by 'traditional'",
    )
    p.add_argument(
        "--eps",
        type=float,
        default=None,
        metavar="E",
        help="violation probability in (0, 1) (default: the scenario's)",
    )
    p.add_argument("--obstacles", default="penalty", choices=OBSTACLE_FORMS,
                   help="obstacle term (default penalty, the per-stage hinge; vo_point is the "
                        "single-point form that loops at a dead-centre crossing)")
    p.add_argument("--vo-side", default="ray", choices=VO_SIDE_RULES,
                   help="vo_cone: pass on the side the relative velocity already lies on "
                        "(ray, default) or always to starboard")
    p.add_argument("--seed", type=int_arg(0), default=0, metavar="S", help="noise seed (default 0)")
    p.add_argument("--backend", default="clarabel", choices=sorted(BACKENDS),
                   help="QP backend (default clarabel)")
    p.add_argument("--kernels", default="numpy", choices=KERNELS,
                   help="rollout, linearisation and covariance kernels (default numpy; numba: "
                        "pip install 'pmpc-edu[fast]')")
    p.add_argument(
        "--T-sim",
        dest="T_sim",
        type=float_arg(),
        default=None,
        metavar="T",
        help="simulated time [s] (default: the scenario's)",
    )
    p.add_argument("--json", required=True, metavar="OUT", help="metrics file to write")
    p.add_argument(
        "--save",
        default=None,
        metavar="PREFIX",
        help="also save the run as PREFIX.npz / PREFIX.json",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_simulate)


def _cmd_simulate(args) -> int:
    from . import scenarios
    from .mpc.formulation import Formulation
    from .outputs import Outputs, check_output_file
    from .reproduce import simulate_job, write_json
    from .simulate import SimResult, number_of_steps
    from .validation import check_eps, check_positive

    # Check every argument and output path before the (long) run, naming the option.
    eps = None if args.eps is None else check_eps("--eps", args.eps)
    try:
        formulation = Formulation.from_options(args.controller, args.tightening, eps,
                                               args.obstacles, vo_side=args.vo_side)
    except ValueError as exc:
        raise ValueError(f"--tightening: {exc}") from None
    T_sim = None if args.T_sim is None else check_positive("--T-sim", args.T_sim)
    out = check_output_file("--json", args.json)
    saves = SimResult.paths(args.save) if args.save else ()
    for path in saves:
        check_output_file("--save", path)
    if out in saves:
        raise ValueError(f"--json and --save name the same file {out}")
    sc = scenarios.load(args.scenario)
    if T_sim is not None:
        try:
            number_of_steps(T_sim, sc.mpc.Ts)
        except ValueError as exc:
            raise ValueError(f"--T-sim: {exc}") from None
    result, metrics = simulate_job(
        sc, formulation, args.seed, T_sim=T_sim,
        progress=False if args.no_progress else None, backend=args.backend,
        kernels=args.kernels,
    )
    with Outputs() as tx:
        write_json(out, metrics, outputs=tx)
        if args.save:
            result.save(args.save, outputs=tx)
    if result.aborted:
        a = result.aborted
        print(f"pmpc-edu simulate: the run stopped at step {a['step']} (t = {a['t']:g} s): "
              f"{a['reason']}; the {a['step']} steps before are in {out}"
              + (f" and {args.save}.npz/.json" if args.save else ""), file=sys.stderr)
        return EXIT_ERROR
    print(
        f"{args.controller} on {metrics['meta']['scenario']}: IAE x {metrics['iae_x']:.3f}, "
        f"y {metrics['iae_y']:.3f} m s; wall time {metrics['meta']['wall_time_s']:.1f} s; "
        f"metrics in {out}"
    )
    return 0


def _add_reproduce_parser(subparsers) -> None:
    from .mpc.backends import BACKENDS

    p = subparsers.add_parser("reproduce", help="both controllers, Figs. 4-11, results.json/.md")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.add_argument("--seed", type=int_arg(0), default=0, metavar="S", help="noise seed (default 0)")
    p.add_argument("--fast", action="store_true", help="short run (8 s) for a smoke test")
    p.add_argument(
        "--formats",
        default="png,pdf",
        metavar="LIST",
        help="comma-separated figure formats: png, pdf, svg (default png,pdf)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--backend", default="clarabel", choices=sorted(BACKENDS),
                   help="QP backend (default clarabel)")
    p.add_argument("--jobs", type=int_arg(1, 2), default=2, metavar="J",
                   help="processes, 1 or 2 (default 2: the two loops and the figures side by "
                        "side; the results do not depend on it)")
    p.set_defaults(func=_cmd_reproduce)


def _cmd_reproduce(args) -> int:
    from .outputs import check_output_dir
    from .reproduce import check_formats, reproduce, results_markdown

    check_output_dir("--out", args.out)
    try:
        check_formats(args.formats)
    except ValueError as exc:
        raise ValueError(f"--formats: {exc}") from None
    results = reproduce(
        args.out,
        seed=args.seed,
        fast=args.fast,
        formats=args.formats,
        progress=False if args.no_progress else None,
        backend=args.backend,
        jobs=args.jobs,
    )
    print(results_markdown(results))
    print(f"results in {args.out}; wall time {results['meta']['wall_time_s']:.1f} s")
    return 0


def _add_montecarlo_parser(subparsers) -> None:
    from .montecarlo import add_parser

    add_parser(subparsers)


def _add_bench_parser(subparsers) -> None:
    from .bench import add_parser

    add_parser(subparsers)


def _add_animate_parser(subparsers) -> None:
    from .animate import add_parser

    add_parser(subparsers)


def _add_student_copy_parser(subparsers) -> None:
    from .course import add_parser

    add_parser(subparsers)


def _add_docs_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "docs", help="build the course site (theory, executed lessons, API) into DIR"
    )
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (DIR/index.html)")
    p.add_argument("--source", default=None, metavar="DIR",
                   help="project checkout (default: the current directory or a parent)")
    p.add_argument("--cache", default=None, metavar="DIR",
                   help="sources, doctrees and executed lessons (default SOURCE/build/site)")
    p.add_argument("--execute", default="cache", choices=("cache", "force", "off"),
                   help="run the lessons: cache (default), force or off")
    p.add_argument("--quiet", action="store_true", help="print only Sphinx's warnings")
    p.set_defaults(func=_cmd_docs)


def _cmd_docs(args) -> int:
    from .site import build_site

    try:
        index = build_site(args.out, source=args.source, cache=args.cache,
                           execute=args.execute, quiet=args.quiet)
    except RuntimeError as exc:
        print(f"pmpc-edu: error: {exc}", file=sys.stderr)
        return 1
    print(f"site in {index.parent}; open {index}")
    return 0


_COMMANDS = (
    _add_scenario_parser,
    _add_simulate_parser,
    _add_reproduce_parser,
    _add_montecarlo_parser,
    _add_bench_parser,
    _add_student_copy_parser,
    _add_animate_parser,
    _add_docs_parser,
)


def build_parser() -> argparse.ArgumentParser:
    """The ``pmpc-edu`` argument parser with one subparser per command."""
    parser = _Parser(
        prog="pmpc-edu",
        description="Probabilistic nonlinear MPC of a USV, for teaching (after Cerci & Yalcin).",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    parser.add_argument("--debug", action="store_true",
                        help="print the traceback of an unexpected error")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for add in _COMMANDS:
        add(subparsers)
    for command in subparsers.choices.values():  # --debug also after the command name
        command.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                             help="print the traceback of an unexpected error")
    return parser


def main(argv=None) -> int:
    """Run ``pmpc-edu`` with ``argv`` (default ``sys.argv[1:]``); return the exit code.

    Returns 0 on success and 2 on bad input: a :class:`ValueError` from a command is printed as
    one line ``pmpc-edu: error: <message>`` on stderr, without a traceback. Bad usage is
    reported by argparse in one line and also returns 2; ``--help`` returns 0. Any other
    exception prints one line and the path of a log file with the traceback (``--debug``:
    the traceback itself) and returns 1; Ctrl-C returns 130.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:  # argparse: --help / --version (0) or bad usage (2)
        return exc.code if isinstance(exc.code, int) else EXIT_USAGE
    args.argv = [a for a in argv if a != "--debug"]
    try:
        with warnings.catch_warnings():
            warnings.showwarning = _one_line_warning
            return args.func(args)
    except ValueError as exc:
        message = " ".join(str(exc).splitlines())
        print(f"pmpc-edu: error: {message}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("pmpc-edu: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as exc:  # noqa: BLE001 - the last resort: one line and a log
        return _unexpected(exc, args)


def _one_line_warning(message, category, filename, lineno, file=None, line=None):
    """Warnings (e.g. a :class:`pmpc_edu.ScenarioWarning`) as one line on stderr."""
    print(f"pmpc-edu: warning: {category.__name__}: {message}", file=sys.stderr)


def _unexpected(exc: Exception, args) -> int:
    """One line for an unexpected error; the traceback goes to a log file (or, with
    ``--debug``, to stderr)."""
    text = traceback.format_exc()
    line = " ".join("".join(traceback.format_exception_only(type(exc), exc)).split())
    if getattr(args, "debug", False):
        print(text, file=sys.stderr, end="")
        print(f"pmpc-edu: internal error: {line}", file=sys.stderr)
        return EXIT_ERROR
    folder = os.environ.get("PMPC_EDU_LOG_DIR") or tempfile.gettempdir()
    stamp = time.strftime("%Y%m%d-%H%M%S")
    try:
        os.makedirs(folder, exist_ok=True)
        fd, log = tempfile.mkstemp(prefix=f"pmpc-edu-{stamp}-", suffix=".log", dir=folder)
        with os.fdopen(fd, "w") as fh:
            fh.write(f"pmpc-edu {' '.join(getattr(args, 'argv', []))}\n{text}")
        where = f"traceback in {log}"
    except OSError:
        where = "no log could be written; run with --debug for the traceback"
    print(f"pmpc-edu: internal error: {line} ({where}; --debug prints it)", file=sys.stderr)
    return EXIT_ERROR


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
