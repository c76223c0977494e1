"""``python -m app``: serve the study, apply migrations, run a pilot, fit the human model,
pay participants."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from app.config import Settings, SettingsError, ensure_development_secrets

if TYPE_CHECKING:
    from app.services.simulated import PilotModel


def _load_settings() -> Settings:
    try:
        settings = Settings()
    except SettingsError as exc:
        sys.exit(f"calib: {exc}")
    except ValueError as exc:  # pydantic's validation error names the variable
        sys.exit(f"calib: invalid settings: {exc}")
    return settings


def cmd_migrate(_args: argparse.Namespace) -> int:
    from app.migrate import upgrade

    settings = _load_settings()
    upgrade(settings.resolved_database_url)
    print(f"migrated {settings.resolved_database_url.split('@')[-1]}")
    return 0


def _prepare_study(settings: Settings) -> str:
    """Store the stimulus bundle (generated first if missing) and the study config."""
    from app.services.stimuli import StimulusError, prepare
    from app.services.study_config import StudyConfigError, load_study_config

    try:
        config = load_study_config(settings.study_config)
        if settings.is_production and config.has_example_prolific_code:
            sys.exit(
                "calib: refusing to start in production: the study config's Prolific "
                f"completion code is the shipped example ({config.prolific_code}), which "
                "anyone can read; set your Prolific study's own code in a study config "
                "named by CALIB_STUDY_CONFIG (a study that does not recruit on Prolific "
                "needs an unguessable value there too)"
            )
        stimulus_set = prepare(
            settings.resolved_database_url,
            settings.resolved_stimuli,
            config.data,
            config.hash,
            cache_dir=settings.var_dir / "cache" / "planner",
        )
    except (StimulusError, StudyConfigError) as exc:
        sys.exit(f"calib: {exc}")
    prepared = f"{settings.resolved_stimuli} (content hash {stimulus_set.content_hash[:12]})"
    # what the planner warned about when it generated the bundle (an unrepresentative pool)
    for warning in stimulus_set.bundle.get("warnings") or ():
        prepared += f"\n  stimuli warning: {warning}"
    return prepared


def cmd_serve(args: argparse.Namespace) -> int:
    import uvicorn

    from app.logs import uvicorn_log_config
    from app.migrate import upgrade

    settings = _load_settings()
    generated = ensure_development_secrets(settings)
    # Everything that must happen once happens here, before the workers start.
    upgrade(settings.resolved_database_url)
    prepared = _prepare_study(settings)

    base = f"http://{args.host}:{args.port}"
    print(f"calib serving on {base} ({settings.env.value}, {args.workers} worker(s))")
    print(f"  participant link: {base}/study")
    if not settings.is_production:
        print(f"  try it yourself:  {base}/study?debug=1  (debug mode: never counted)")
    else:
        from app.services.debug_links import make_debug_token

        link = make_debug_token(settings.secret_key, 24)
        print(f"  try it yourself:  {base}/study?debug={link}  (debug mode, valid 24 h)")
    print(f"  admin dashboard:  {base}/admin")
    print(f"  stimuli: {prepared}")
    if generated:
        secrets_file = settings.var_dir / "secrets.json"
        print(f"  development secrets (from {secrets_file}):")
        if "admin_password" in generated:
            print(f"    admin password: {generated['admin_password']}")
        if "admin_token" in generated:
            print(f"    admin API token: {generated['admin_token']}")
    sys.stdout.flush()
    os.environ.setdefault("CALIB_VAR_DIR", str(settings.var_dir))
    uvicorn.run(
        "app.main:create_app",
        factory=True,
        host=args.host,
        port=args.port,
        workers=args.workers,
        log_level=settings.log_level,
        log_config=uvicorn_log_config(),
        # X-Forwarded-For and -Proto are believed only from the listed proxies (uvicorn's
        # own check); from anyone else a client could claim any address or scheme.
        proxy_headers=bool(settings.trusted_proxy_networks),
        forwarded_allow_ips=",".join(str(n) for n in settings.trusted_proxy_networks) or None,
        timeout_graceful_shutdown=10,
        # Longer than clients' and proxies' idle keep-alive, so that the server is never
        # the side that closes a connection a client is about to reuse.
        timeout_keep_alive=75,
        # The standard asyncio loop, not uvloop: under saturation uvloop kept serving the
        # connections it was already busy with and left new ones (each participant's
        # first request) waiting 13 s at p95; asyncio is fair to them and no slower here.
        loop="asyncio",
    )
    return 0


def cmd_backup(args: argparse.Namespace) -> int:
    from pathlib import Path

    from app.backup import BackupError, backup_sqlite, default_backup_path

    settings = _load_settings()
    destination = Path(args.out) if args.out else default_backup_path(settings.var_dir)
    try:
        summary = backup_sqlite(settings.resolved_database_url, destination)
    except BackupError as exc:
        sys.exit(f"calib: {exc}")
    print(f"backed up {summary['participants']} participants to {summary['path']}")
    return 0


def cmd_pilot(args: argparse.Namespace) -> int:
    import json

    from app.services.pilot import run_http_pilot
    from app.services.simulated import PilotModel, model_from_bundle
    from app.services.stimuli import StimulusError, load_bundle

    settings = _load_settings()
    try:  # the belief and human parameters the stimuli were planned with, if at hand
        model = model_from_bundle(load_bundle(settings.resolved_stimuli))
    except StimulusError:
        model = PilotModel()
    try:
        model = _pilot_model(model, args)
    except ValueError as exc:
        sys.exit(f"calib: {exc}")
    from app.services.debug_links import make_debug_token

    if args.base_url:
        # The server's own secret key signs the pilot's debug link, so a pilot against a
        # production server needs the same CALIB_SECRET_KEY as the server.
        link = make_debug_token(settings.secret_key, 24) if settings.secret_key else None
        result = run_http_pilot(args.base_url, args.n, args.seed, model=model, debug_link=link)
    else:
        from fastapi.testclient import TestClient

        from app.config import ensure_development_secrets
        from app.main import create_app
        from app.migrate import upgrade

        ensure_development_secrets(settings)
        upgrade(settings.resolved_database_url)
        _prepare_study(settings)
        with TestClient(create_app(settings)) as client:
            link = make_debug_token(settings.secret_key, 24)
            result = run_http_pilot(
                "", args.n, args.seed, model=model, client=client, debug_link=link
            )
    print(json.dumps(result, indent=2))
    return 0 if result["n_errors"] == 0 else 1


def _pilot_model(model: PilotModel, args: argparse.Namespace) -> PilotModel:
    """The pilot model with the command line's belief and response options applied."""
    import dataclasses

    belief = {
        k: getattr(args, k) for k in ("gamma", "weight", "d0") if getattr(args, k) is not None
    }
    changes: dict[str, Any] = {}
    if belief:
        changes["belief"] = dataclasses.replace(model.belief, **belief)
    if args.response is not None:
        changes["response"] = args.response
    if args.lapse is not None:
        changes["lapse"] = args.lapse
    if args.gamma_sd is not None:
        changes["gamma_sd"] = args.gamma_sd
    return dataclasses.replace(model, **changes) if changes else model


def _config_path(name: str) -> tuple[str, Path]:
    """``--write-config``: a bare name is planner/configs/NAME.json; a path is itself. The
    version is the file's stem."""
    import planner.config

    if "/" in name or name.endswith(".json"):
        path = Path(name)
    else:
        path = Path(planner.config.__file__).parent / "configs" / f"{name}.json"
    return path.stem, path


def _print_human_model(report: dict[str, Any], seconds: float) -> None:
    def number(value: object) -> str:
        return "-" if value is None else f"{value:.4g}"

    selection = report["selection"]
    scope = [
        f"mode {selection['mode']}",
        "completed and incomplete" if selection["include_partial"] else "completed only",
        f"robot {report['robot']}" if report["robot"] else "all robots",
        f"condition {report['condition']}" if report["condition"] else "all conditions",
    ]
    print(
        f"human model ({report['kind']}, prior {report['prior']:g}) fitted to "
        f"{report['n_participants']} participants, {report['n_points']} answers "
        f"({', '.join(scope)})"
    )
    print(f"{'parameter':<10} {'estimate':>10}   {'95 % interval':<24} {'planner':>8}")
    for name, p in report["parameters"].items():
        lo, hi = p["ci95"] if p["ci95"] else (None, None)
        interval = f"[{number(lo)}, {number(hi)}]"
        if p.get("open_ends"):
            interval += " open"
        planner_value = number(report["planner_config"].get(name))
        print(f"{name:<10} {number(p['estimate']):>10}   {interval:<24} {planner_value:>8}")
    print(f"log-likelihood {report['log_likelihood']:.2f}; fitted in {seconds:.2f} s")
    for note in report["notes"]:
        print(f"note: {note}")


def cmd_fit_human(args: argparse.Namespace) -> int:
    import json
    import time

    from pydantic import ValidationError
    from sqlalchemy.orm import Session

    from app.admin_schemas import HumanModelQuery
    from app.db import build_engine
    from app.services.human_model import NoDataError, fit_human_model, fitted_planner_config
    from planner import PlannerError
    from planner.config import load_config

    settings = _load_settings()
    try:
        query = HumanModelQuery(
            mode=args.mode, include=args.include, robot=args.robot, condition=args.condition
        )
    except ValidationError as exc:
        sys.exit(f"calib: {exc}")
    if args.write_config:
        version, path = _config_path(args.write_config)
        if path.exists() and not args.force:
            sys.exit(f"calib: {path} exists; pass --force to replace it")
    engine = build_engine(settings.resolved_database_url)
    started = time.perf_counter()
    try:
        with Session(engine) as session:
            model = fit_human_model(
                session, query.selection(), query.robot_name(), query.condition_name()
            )
    except NoDataError as exc:
        sys.exit(f"calib: {exc}")
    finally:
        engine.dispose()
    seconds = time.perf_counter() - started
    text = json.dumps(model.report, indent=2, allow_nan=False) + "\n"
    if args.json == "-":
        sys.stdout.write(text)
    elif args.json:
        Path(args.json).write_text(text)
    if args.json != "-":
        _print_human_model(model.report, seconds)
    if args.write_config:
        try:
            base = load_config(args.base_config) if args.base_config else None
            config = fitted_planner_config(model, version, base)
        except PlannerError as exc:
            sys.exit(f"calib: {exc}")
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(config.to_dict(), indent=2) + "\n")
        where = sys.stderr if args.json == "-" else sys.stdout
        print(f"wrote planner config {version!r} to {path}", file=where)
    return 0


def cmd_power(args: argparse.Namespace) -> int:
    import json

    from sqlalchemy.orm import Session

    from app.db import build_engine
    from app.services.dashboard import get_study
    from app.services.power import estimate_power
    from app.services.stimuli import load_bundle

    settings = _load_settings()
    bundle = load_bundle(Path(args.bundle) if args.bundle else settings.resolved_stimuli)
    n = args.n_per_condition
    if n is None:
        engine = build_engine(settings.resolved_database_url)
        with Session(engine) as session:
            n = get_study(session).target_per_condition
        engine.dispose()
        if n is None:
            raise SystemExit("calib: no target N per condition is set; pass --n-per-condition")
    from app.vocabulary import ADAPTIVE, CONDITIONS

    conditions = (*CONDITIONS, ADAPTIVE) if args.adaptive else CONDITIONS
    result = estimate_power(
        bundle, n, runs=args.runs, alpha=args.alpha, seed=args.seed, conditions=conditions
    )
    print(json.dumps(result, indent=2))
    return 0


PAYOUT_COLUMNS = (
    ("participant_id", "participant"),
    ("platform", "platform"),
    ("mode", "mode"),
    ("action", "action"),
    ("worker_id", "worker"),
    ("assignment_id", "assignment"),
    ("amount", "amount"),
    ("state", "state"),
    ("note", "note"),
)


def payout_table(calls: list[dict[str, object]]) -> str:
    """The calls as a plain text table, one a line."""
    rows = [[title for _key, title in PAYOUT_COLUMNS]]
    rows += [["" if c[key] is None else str(c[key]) for key, _t in PAYOUT_COLUMNS] for c in calls]
    widths = [max(len(row[i]) for row in rows) for i in range(len(PAYOUT_COLUMNS) - 1)]
    return "\n".join(
        "  ".join(
            [*(cell.ljust(w) for cell, w in zip(row, widths, strict=False)), row[-1]]
        ).rstrip()
        for row in rows
    )


def cmd_payouts(args: argparse.Namespace) -> int:
    import json

    from sqlalchemy.orm import Session

    from app.db import build_engine
    from app.migrate import is_up_to_date
    from app.services import payouts
    from app.services.platforms import Platforms

    settings = _load_settings()
    url = settings.resolved_database_url
    if not is_up_to_date(url):
        sys.exit("calib: the database is not migrated; run python -m app migrate first")
    platforms = Platforms.from_settings(settings)
    engine = build_engine(url)
    try:
        with Session(engine, expire_on_commit=False) as session:
            if args.send:
                result = payouts.send(session, platforms, repay_unconfirmed=args.repay_unconfirmed)
            else:
                result = payouts.summary(payouts.plan(session, platforms))
    finally:
        engine.dispose()
    result["sent"] = bool(args.send)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(payout_table(result["calls"]))
        counts = ", ".join(f"{n} {state}" for state, n in sorted(result["counts"].items()))
        what = "sent" if args.send else "dry run, nothing sent (--send sends)"
        print(f"\n{len(result['calls'])} calls: {counts or 'none'} ({what})")
    failed = result["counts"].get("failed", 0) + result["counts"].get("pending", 0)
    return 1 if args.send and failed else 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m app", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    serve = sub.add_parser("serve", help="migrate, prepare the stimuli and serve the study")
    serve.add_argument("--host", default=os.environ.get("HOST", "127.0.0.1"))
    serve.add_argument("--port", type=int, default=int(os.environ.get("PORT", "8000")))
    serve.add_argument("--workers", type=int, default=int(os.environ.get("WORKERS", "1")))
    serve.set_defaults(func=cmd_serve)

    migrate = sub.add_parser("migrate", help="apply the database migrations and exit")
    migrate.set_defaults(func=cmd_migrate)

    backup = sub.add_parser("backup", help="copy the SQLite database consistently, even in use")
    backup.add_argument("--out", help="file to write (default var/backups/calib-TIME.sqlite3)")
    backup.set_defaults(func=cmd_backup)

    pilot = sub.add_parser(
        "pilot", help="run N simulated participants through the HTTP API in mode debug"
    )
    pilot.add_argument("--n", type=int, default=30, help="simulated participants (default 30)")
    pilot.add_argument("--seed", type=int, default=None)
    pilot.add_argument(
        "--base-url",
        default=None,
        help="a running server (default: the app in process, on the configured database)",
    )
    pilot.add_argument(
        "--response",
        choices=("threshold", "bernoulli"),
        default=None,
        help="threshold (default): b > 0.5, flipped with the lapse rate; "
        "bernoulli: each point selected with probability (1 - lapse) b + lapse / 2",
    )
    pilot.add_argument("--lapse", type=float, default=None, help="everyone's lapse rate")
    pilot.add_argument(
        "--gamma-sd", type=float, default=None, help="spread of log gamma (0: one gamma)"
    )
    pilot.add_argument("--gamma", type=float, default=None, help="the belief model's gamma")
    pilot.add_argument("--weight", type=float, default=None, help="the belief model's weight")
    pilot.add_argument("--d0", type=float, default=None, help="the belief model's d0")
    pilot.set_defaults(func=cmd_pilot)

    fit = sub.add_parser(
        "fit-human",
        help="fit the belief model and a lapse rate to the participants' estimates",
        description="Maximum-likelihood fit of the human belief model (docs/protocol.md, "
        "section 8) to the stored reachability estimates of the analysis's selection.",
    )
    fit.add_argument("--robot", default=None, help="one robot (default: all)")
    fit.add_argument("--condition", default=None, help="one condition (default: all)")
    fit.add_argument("--mode", default=None, help="live (default), sandbox or debug (pilot)")
    fit.add_argument("--include", default=None, help="partial: count incomplete participants")
    fit.add_argument("--json", default=None, metavar="FILE", help="write the JSON ('-': stdout)")
    fit.add_argument(
        "--write-config",
        default=None,
        metavar="NAME",
        help="write a planner config with the fitted belief: planner/configs/NAME.json, "
        "or the path given; its version is the file's stem",
    )
    fit.add_argument(
        "--base-config",
        default=None,
        help="the config to start from (default: the one the stimuli were planned with)",
    )
    fit.add_argument("--force", action="store_true", help="replace an existing config file")
    fit.set_defaults(func=cmd_fit_human)

    power = sub.add_parser("power", help="power of each test at N per condition, by simulation")
    power.add_argument("--n-per-condition", type=int, default=None, help="default: the target")
    power.add_argument("--runs", type=int, default=200)
    power.add_argument("--alpha", type=float, default=0.05)
    power.add_argument("--seed", type=int, default=0)
    power.add_argument(
        "--adaptive", action="store_true", help="a four-condition design (section 9)"
    )
    power.add_argument("--bundle", default=os.environ.get("CALIB_STIMULI"), help="bundle JSON")
    power.set_defaults(func=cmd_power)

    payout = sub.add_parser(
        "payouts",
        help="approve, reject and pay the reviewed participants on MTurk and Prolific",
        description="Without --send, a dry run: what would be sent, nothing stored.",
    )
    payout.add_argument("--send", action="store_true", help="send the calls (else a dry run)")
    payout.add_argument("--json", action="store_true", help="JSON instead of a table")
    payout.add_argument(
        "--repay-unconfirmed",
        action="store_true",
        help="pay again Prolific bulk bonuses whose pay request was never answered "
        "(check on Prolific first that they were not paid)",
    )
    payout.set_defaults(func=cmd_payouts)

    args = parser.parse_args(argv)
    result: int = args.func(args)
    return result


if __name__ == "__main__":
    raise SystemExit(main())
