"""Command line: ``python -m planner {generate,simulate,tune,exact,sensitivity,compile,robot}``.

Each command's module exposes ``add_parser(subparsers)``, which adds its parser and sets
``func`` (called with the parsed arguments, returning an exit code); ``generate`` and
``compile`` are here (planner.compiled stays free of the planner it compiles for). A
module that fails to import fails the command line, with its own traceback: nothing is
hidden.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from planner import PlannerError, __version__
from planner.parallel import add_ray_argument, check_ray


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """The ``generate`` subcommand."""
    p = subparsers.add_parser(
        "generate",
        help="write the stimulus bundle (docs/protocol.md, section 4)",
        description="Plan all robots x conditions and write the bundle.",
    )
    p.add_argument("--out", required=True, type=Path, help="bundle JSON file to write")
    p.add_argument(
        "--config",
        type=Path,
        default=None,
        help="config JSON (default: planner/configs/tuned-v1.json)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        help="processes to use (default: the config's 'workers')",
    )
    add_ray_argument(p)
    p.add_argument(
        "--robot",
        action="append",
        default=[],
        type=Path,
        metavar="FILE",
        help="a robot file to plan besides the config's robots (repeatable)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress display")
    p.set_defaults(func=run_generate)


def run_generate(args: argparse.Namespace) -> int:
    from planner.bundle import Progress, generate_bundle, make_tasks
    from planner.config import load_config

    config = with_robot_files(load_config(args.config), args.robot)
    progress = Progress(len(make_tasks(config)) + len(config.robots), enabled=not args.quiet)
    bundle = generate_bundle(config, workers=args.workers, progress=progress, ray=args.ray)
    for warning in bundle["warnings"]:  # also with --quiet: a warning is not progress
        print(f"warning: {warning}", file=sys.stderr, flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_name(args.out.name + ".tmp")
    tmp.write_text(json.dumps(bundle, separators=(",", ":"), sort_keys=True) + "\n")
    tmp.replace(args.out)
    progress.message(f"wrote {args.out} (content_hash {bundle['content_hash']})")
    return 0


def with_robot_files(config: Any, files: list[Path]) -> Any:
    """``config`` with the robot ``files`` added to its ``robots`` (``generate --robot``;
    a robot the config already plans, by name or file, is refused)."""
    import dataclasses

    from planner.config import robot_name
    from planner.robot import load_robot

    if not files:
        return config
    have = {robot_name(entry): entry for entry in config.robots}
    added = []
    for path in files:
        robot = load_robot(path)  # a missing or bad file fails here, by its path
        if robot.name in have:
            raise PlannerError(
                f"--robot {path}: robot {robot.name} is already planned ({have[robot.name]!r})"
            )
        have[robot.name] = str(path)
        added.append(str(path))
    return dataclasses.replace(config, robots=(*config.robots, *added))


def add_compile_parser(subparsers: argparse._SubParsersAction) -> None:
    """The ``compile`` subcommand."""
    p = subparsers.add_parser(
        "compile",
        help="compile REMP's NLP functions into the cache (faster solves, same solutions)",
        description=(
            "Compile each robot's REMP NLP functions to machine code in the cache "
            "(CALIB_CACHE_DIR, default var/cache/planner), where generate, simulate and the "
            "study server's live planners find them."
        ),
    )
    p.add_argument("--config", type=Path, default=None, help="config JSON (default: tuned-v1)")
    p.add_argument("--robots", default=None, help="comma-separated robots (default: the config's)")
    p.set_defaults(func=run_compile)


def run_compile(args: argparse.Namespace) -> int:
    from planner.compiled import CompileError, compiler, intact
    from planner.config import load_config
    from planner.reachability import cache_dir
    from planner.remp import build_remp
    from planner.robot import load_robot

    config = load_config(args.config)
    robots = args.robots.split(",") if args.robots else list(config.robots)
    unknown = sorted(set(robots) - set(config.robots))
    if unknown:
        print(
            f"compile: unknown robot(s) {unknown}; the config has {list(config.robots)}",
            file=sys.stderr,
        )
        return 2
    if compiler() is None:
        print(
            "compile: no C compiler (set CC, or install gcc); the solves use CasADi's own "
            "evaluation",
            file=sys.stderr,
        )
        return 1
    directory = cache_dir()
    for name in robots:
        remp = build_remp(load_robot(name), config.for_robot(name).remp)
        path = remp.library(directory)
        if intact(path):
            print(f"robot {name}: NLP compiled already ({path})", flush=True)
            continue
        print(f"robot {name}: compiling the NLP ...", flush=True)
        try:
            seconds = remp.compile(directory)["base"]
        except CompileError as exc:
            print(f"robot {name}: the NLP: {exc}", file=sys.stderr)
            return 1
        print(f"robot {name}: NLP compiled in {seconds:.1f} s ({path})", flush=True)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m planner",
        description="REMP planner: reachability-expressive demonstrations and baselines.",
    )
    parser.add_argument("--version", action="version", version=f"planner {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    subparsers.required = True
    from planner import exact, robot_import, sensitivity, simulation, tune

    add_parser(subparsers)
    for module in (simulation, tune, exact, sensitivity):
        module.add_parser(subparsers)
    add_compile_parser(subparsers)
    robot_import.add_parser(subparsers)
    # ``simulate`` has two modes; the adaptive one lives in planner.adaptive, which builds
    # on the simulation (so the simulation does not import it back).
    subparsers.choices["simulate"].set_defaults(func=run_simulate)
    return parser


def run_simulate(args: argparse.Namespace) -> int:
    from planner import adaptive, simulation

    if args.mode == "adaptive":
        return adaptive.run_adaptive(args)
    return simulation.run_simulate(args)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        check_ray(getattr(args, "ray", None))  # before any work
        return int(args.func(args))
    except PlannerError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
