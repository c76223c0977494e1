"""Command line: ``python -m planner {generate,simulate,tune,exact,sensitivity} ...``.

Subcommands are registered from :data:`SUBCOMMANDS`: each entry names a module
exposing ``add_parser(subparsers)``, which adds its parser and sets
``func`` (called with the parsed arguments, returning an exit code). A module
that is not there yet still shows in ``--help`` with a placeholder.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from pathlib import Path

from planner import PlannerError, __version__

# name -> (module providing add_parser, one-line help used by the placeholder)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "generate": ("planner.cli", "write the stimulus bundle (STUDY.md section 4)"),
    "simulate": ("planner.simulation", "simulate the calibration and the game; write results"),
    "tune": ("planner.tune", "grid search of the planner's hyper-parameters"),
    "exact": ("planner.exact", "Algorithm 3 (exact search) against greedy on a reduced S x G"),
    "sensitivity": ("planner.sensitivity", "belief-model sensitivity of the simulated ordering"),
}


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """The ``generate`` subcommand."""
    p = subparsers.add_parser(
        "generate",
        help=SUBCOMMANDS["generate"][1],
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
    p.add_argument("--quiet", action="store_true", help="no progress display")
    p.set_defaults(func=run_generate)


def run_generate(args: argparse.Namespace) -> int:
    from planner.bundle import Progress, generate_bundle, make_tasks
    from planner.config import load_config

    config = load_config(args.config)
    progress = Progress(len(make_tasks(config)) + len(config.robots), enabled=not args.quiet)
    bundle = generate_bundle(config, workers=args.workers, progress=progress)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_name(args.out.name + ".tmp")
    tmp.write_text(json.dumps(bundle, separators=(",", ":"), sort_keys=True) + "\n")
    tmp.replace(args.out)
    progress.message(f"wrote {args.out} (content_hash {bundle['content_hash']})")
    return 0


def _placeholder(
    name: str,
    help_text: str,
    subparsers: argparse._SubParsersAction,
    reason: str = "not available yet",
) -> None:
    p = subparsers.add_parser(name, help=f"{help_text} ({reason})")
    p.add_argument("rest", nargs=argparse.REMAINDER)

    def run(_args: argparse.Namespace) -> int:
        print(f"planner {name}: {reason}", file=sys.stderr)
        return 2

    p.set_defaults(func=run)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m planner",
        description="REMP planner: reachability-expressive demonstrations and baselines.",
    )
    parser.add_argument("--version", action="version", version=f"planner {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    subparsers.required = True
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        try:
            module = (
                sys.modules[__name__]
                if module_name == __name__
                else importlib.import_module(module_name)
            )
        except ModuleNotFoundError as exc:
            if exc.name != module_name:
                raise
            _placeholder(name, help_text, subparsers)
            continue
        except Exception as exc:  # a broken sibling command must not take the others down
            _placeholder(
                name, help_text, subparsers, f"unavailable: {module_name} failed to import: {exc!r}"
            )
            continue
        if not hasattr(module, "add_parser"):  # the module exists but has no command yet
            _placeholder(name, help_text, subparsers)
            continue
        module.add_parser(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except PlannerError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
