"""``python -m app``: serve the study, apply migrations, run a pilot, fit the human model,
create and manage the MTurk HITs, pay participants."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from app.config import ServeSettings, Settings, SettingsError, ensure_development_secrets

if TYPE_CHECKING:
    from app.services.analysis.simulated import PilotModel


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
    from app.services.study.stimuli import StimulusError, prepare
    from app.services.study.study_config import StudyConfigError, load_study_config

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
            cache_dir=settings.resolved_cache_dir,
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
    try:
        listen = ServeSettings()
    except ValueError as exc:  # pydantic's validation error names the variable
        sys.exit(f"calib: invalid settings: {exc}")
    host = listen.host if args.host is None else args.host
    port = listen.port if args.port is None else args.port
    workers = listen.workers if args.workers is None else args.workers
    if not 1 <= port <= 65535:
        sys.exit(f"calib: --port: expected 1-65535, got {port}")
    if workers < 1:
        sys.exit(f"calib: --workers: expected at least 1, got {workers}")
    generated = ensure_development_secrets(settings)
    # Everything that must happen once happens here, before the workers start.
    upgrade(settings.resolved_database_url)
    prepared = _prepare_study(settings)

    base = f"http://{host}:{port}"
    print(f"calib serving on {base} ({settings.env.value}, {workers} worker(s))")
    print(f"  participant link: {base}/study")
    if not settings.is_production:
        print(f"  try it yourself:  {base}/study?debug=1  (debug mode: never counted)")
    else:
        from app.services.participant.debug_links import make_debug_token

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
        host=host,
        port=port,
        workers=workers,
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

    from app.services.analysis.pilot import run_http_pilot
    from app.services.analysis.simulated import PilotModel, model_from_bundle
    from app.services.study.stimuli import StimulusError, load_bundle

    settings = _load_settings()
    try:  # the belief and human parameters the stimuli were planned with, if at hand
        model = model_from_bundle(load_bundle(settings.resolved_stimuli))
    except StimulusError:
        model = PilotModel()
    try:
        model = _pilot_model(model, args)
    except ValueError as exc:
        sys.exit(f"calib: {exc}")
    from app.services.participant.debug_links import make_debug_token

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

    from app.db import build_engine
    from app.services.analysis.human_model import (
        NoDataError,
        fit_human_model,
        fitted_planner_config,
    )
    from app.services.analysis.schemas import HumanModelQuery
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
    from app.services.analysis.power import estimate_power
    from app.services.review.dashboard import get_study
    from app.services.study.stimuli import load_bundle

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
    from app.services.recruitment.platforms import Platforms
    from app.services.review import payouts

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


HIT_COLUMNS = (
    ("hit_id", "HIT"),
    ("title", "title"),
    ("status", "status"),
    ("available", "available"),
    ("pending", "pending"),
    ("completed", "completed"),
    ("expiration", "expiration"),
    ("endpoint", "endpoint"),
)
# The create options' flags, to name a refused value as the command line gave it.
HIT_FLAGS = {
    "reward": "--reward",
    "assignments": "--assignments",
    "lifetime_hours": "--lifetime-hours",
    "url": "--url",
    "title": "--title",
    "description": "--description",
    "keywords": "--keywords",
    "duration_minutes": "--duration-minutes",
    "auto_approve_hours": "--auto-approve-hours",
    "min_approval_rate": "--min-approval-rate",
    "locales": "--locale",
    "add_assignments": "--assignments",
    "extend_hours": "--hours",
}


def hit_table(hits: list[dict[str, Any]]) -> str:
    """The HITs as a plain text table, one a line."""

    def cell(hit: dict[str, Any], key: str) -> str:
        if key == "endpoint":
            return ("sandbox" if hit["sandbox"] else "live") + ("" if hit["recorded"] else " *")
        value = hit[key]
        if key == "expiration" and value:
            return str(value)[:16].replace("T", " ")
        if key == "title" and value and len(value) > 40:
            return value[:39] + "…"
        return "-" if value is None else str(value)

    rows = [[title for _key, title in HIT_COLUMNS]]
    rows += [[cell(h, key) for key, _t in HIT_COLUMNS] for h in hits]
    widths = [max(len(row[i]) for row in rows) for i in range(len(HIT_COLUMNS))]
    return "\n".join(
        "  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)).rstrip() for row in rows
    )


def _refused(exc: Any) -> str:
    """A pydantic refusal of the HIT options, naming the flag."""
    error = exc.errors()[0]
    name = str(error["loc"][0]) if error["loc"] else "options"
    message = str(error["msg"]).removeprefix("Value error, ")
    return f"calib: {HIT_FLAGS.get(name, name)}: {message}"


def _hit_session(settings: Settings) -> Any:
    from sqlalchemy.orm import Session

    from app.db import build_engine
    from app.migrate import is_up_to_date

    url = settings.resolved_database_url
    if not is_up_to_date(url):
        sys.exit("calib: the database is not migrated; run python -m app migrate first")
    return Session(build_engine(url), expire_on_commit=False)


def _endpoint(args: argparse.Namespace, settings: Settings) -> bool:
    """Whether the sandbox is meant: --sandbox or --live, else CALIB_MTURK_SANDBOX."""
    return settings.mturk_sandbox if args.sandbox is None else bool(args.sandbox)


def cmd_hits_create(args: argparse.Namespace) -> int:
    import json

    from pydantic import ValidationError

    from app.services.recruitment import hits
    from app.services.recruitment.platforms import MTurk
    from app.services.recruitment.schemas import HitCreateIn

    settings = _load_settings()
    try:
        body = HitCreateIn.model_validate(
            {
                k: v
                for k, v in {
                    "sandbox": bool(args.sandbox),
                    "reward": args.reward,
                    "assignments": args.assignments,
                    "lifetime_hours": args.lifetime_hours,
                    "exclude_previous": args.exclude_previous,
                    "url": args.url,
                    "title": args.title,
                    "description": args.description,
                    "keywords": args.keywords,
                    "duration_minutes": args.duration_minutes,
                    "auto_approve_hours": args.auto_approve_hours,
                    "min_approval_rate": args.min_approval_rate,
                    "locales": args.locale,
                }.items()
                if v is not None
            }
        )
    except ValidationError as exc:
        sys.exit(_refused(exc))
    spec = body.spec()
    endpoint = "sandbox" if spec.sandbox else "LIVE"
    try:
        url = hits.study_url(spec, settings)
        mturk = hits.require(MTurk.from_settings(settings, spec.sandbox))
    except hits.HitError as exc:
        sys.exit(f"calib: {exc}")
    with _hit_session(settings) as session:
        excluded = len(hits.previous_workers(session, spec.sandbox))
        price = hits.cost(spec.reward, spec.assignments)
        # With --json the summary and the question go to stderr, the HIT alone to stdout.
        out = sys.stderr if args.json else sys.stdout
        summary = [
            f"HIT on MTurk's {endpoint} endpoint: {spec.title}",
            f"  study URL:   {url}",
            f"  {spec.assignments} assignments x {price.reward} USD = {price.rewards} USD"
            f" + MTurk's fee {int(price.fee_rate * 100)} % ({price.fee_per_assignment} USD"
            f" each) = {price.fees} USD",
            f"  total:       {price.total} USD (bonuses, if any, are paid later)",
            f"  lifetime:    {spec.lifetime_hours:g} h; {spec.duration_minutes} min per worker",
            f"  workers:     approval rate >= {spec.min_approval_rate} %, "
            f"locale {', '.join(spec.locales) or 'any'}"
            + (f"; {excluded} earlier participants kept out" if spec.exclude_previous else ""),
        ]
        print("\n".join(summary), file=out)
        if not args.yes:
            print(f"Create this HIT for {price.total} USD? [y/N] ", end="", file=out, flush=True)
            if sys.stdin.readline().strip().lower() not in ("y", "yes"):
                print("\nnot created (answer y, or pass --yes)", file=sys.stderr)
                return 1
        try:
            created = hits.create(session, mturk, spec, url)
        except hits.HitError as exc:
            sys.exit(f"calib: {exc}")
    view = hits.hit_view(created.hit, spec.sandbox, recorded=True)
    if args.json:
        print(json.dumps({"hit": view, "note": created.note}, indent=2, default=str))
        return 0
    if created.note:
        print(f"note: {created.note}")
    print(f"created HIT {view['hit_id']} ({endpoint}), expires {view['expiration']}")
    site = "workersandbox" if spec.sandbox else "worker"
    group = created.hit.get("HITGroupId", "")
    print(f"  workers see it at https://{site}.mturk.com/projects/{group}/tasks")
    return 0


def cmd_hits_list(args: argparse.Namespace) -> int:
    import json

    from app.services.recruitment import hits
    from app.services.recruitment.platforms import MTurk

    settings = _load_settings()
    sandbox = _endpoint(args, settings)
    with _hit_session(settings) as session:
        result = hits.list_hits(session, MTurk.from_settings(settings, sandbox), sandbox)
    if args.json:
        print(json.dumps(result, indent=2, default=str))
    else:
        print(hit_table(result["hits"]))
        where = "sandbox" if sandbox else "live"
        print(f"\n{len(result['hits'])} HITs on MTurk's {where} endpoint (* not created here)")
        if not result["credentials"]:
            print("no MTurk credentials: only the HITs stored by this server are listed")
    if result["error"]:
        print(f"calib: {result['error']}", file=sys.stderr)
        return 1
    return 0


def _hit_change(args: argparse.Namespace, change: str) -> int:
    import json

    from pydantic import ValidationError

    from app.services.recruitment import hits
    from app.services.recruitment.platforms import MTurk
    from app.services.recruitment.schemas import HitExtendIn

    settings = _load_settings()
    if change == "extend":
        try:
            body = HitExtendIn(add_assignments=args.assignments or 0, extend_hours=args.hours or 0)
        except ValidationError as exc:
            sys.exit(_refused(exc))
    with _hit_session(settings) as session:
        stored = hits.sandbox_of(session, args.hit_id)
        sandbox = (
            stored if stored is not None and args.sandbox is None else _endpoint(args, settings)
        )
        try:
            mturk = hits.require(MTurk.from_settings(settings, sandbox))
            if change == "extend":
                view = hits.extend(
                    session, mturk, args.hit_id, body.add_assignments, body.extend_hours
                )
            else:
                view = hits.expire(session, mturk, args.hit_id)
        except hits.HitError as exc:
            sys.exit(f"calib: {exc}")
    if args.json:
        print(json.dumps(view, indent=2, default=str))
    else:
        print(hit_table([view]))
    return 0


def cmd_hits_extend(args: argparse.Namespace) -> int:
    return _hit_change(args, "extend")


def cmd_hits_expire(args: argparse.Namespace) -> int:
    return _hit_change(args, "expire")


def _add_endpoint(parser: argparse.ArgumentParser, required: bool) -> None:
    group = parser.add_mutually_exclusive_group(required=required)
    group.add_argument(
        "--sandbox", dest="sandbox", action="store_const", const=True, help="MTurk's sandbox"
    )
    group.add_argument(
        "--live",
        dest="sandbox",
        action="store_const",
        const=False,
        help="MTurk's live site"
        + ("" if required else " (default: CALIB_MTURK_SANDBOX's, or the HIT's own)"),
    )
    parser.set_defaults(sandbox=None)


def add_hits_parser(sub: Any) -> None:
    hits = sub.add_parser(
        "hits",
        help="create, list, extend and expire the study's HITs on MTurk",
        description="HITs on MTurk through its requester API (the MTurk credentials of the "
        "payouts, CALIB_MTURK_ACCESS_KEY_ID and CALIB_MTURK_SECRET_ACCESS_KEY).",
    )
    actions = hits.add_subparsers(dest="hits_command", required=True)
    create = actions.add_parser(
        "create",
        help="create a HIT whose ExternalQuestion is the study (asks first, with its cost)",
        description="Shows what the HIT costs (reward x assignments + MTurk's fee) and asks "
        "before creating it.",
    )
    _add_endpoint(create, required=True)
    create.add_argument("--reward", required=True, help="USD per assignment (at least 0.01)")
    create.add_argument("--assignments", type=int, required=True, help="workers wanted")
    create.add_argument(
        "--lifetime-hours", type=float, required=True, help="hours the HIT can be taken"
    )
    create.add_argument(
        "--exclude-previous",
        action="store_true",
        help="keep out every worker who took part in an earlier study of this server",
    )
    create.add_argument("--url", help="the study's page (default: CALIB_PUBLIC_URL's /study)")
    create.add_argument("--title")
    create.add_argument("--description")
    create.add_argument("--keywords")
    create.add_argument("--duration-minutes", type=int, help="time per worker (default 60)")
    create.add_argument("--auto-approve-hours", type=float, help="default 72")
    create.add_argument(
        "--min-approval-rate", type=int, help="workers' approval rate in %% (default 95; 0: any)"
    )
    create.add_argument(
        "--locale",
        action="append",
        help="a country the workers live in (ISO code, default US; repeat for more)",
    )
    create.add_argument("--yes", action="store_true", help="create without asking")
    create.add_argument("--json", action="store_true", help="print the HIT as JSON")
    create.set_defaults(func=cmd_hits_create)

    listing = actions.add_parser("list", help="the HITs of an endpoint and their assignments")
    _add_endpoint(listing, required=False)
    listing.add_argument("--json", action="store_true")
    listing.set_defaults(func=cmd_hits_list)

    extend = actions.add_parser("extend", help="add assignments and/or push the expiration")
    extend.add_argument("hit_id")
    extend.add_argument("--assignments", type=int, help="assignments to add")
    extend.add_argument("--hours", type=float, help="hours to add to the expiration")
    _add_endpoint(extend, required=False)
    extend.add_argument("--json", action="store_true")
    extend.set_defaults(func=cmd_hits_extend)

    expire = actions.add_parser("expire", help="expire a HIT now (workers at work may finish)")
    expire.add_argument("hit_id")
    _add_endpoint(expire, required=False)
    expire.add_argument("--json", action="store_true")
    expire.set_defaults(func=cmd_hits_expire)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m app", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    serve = sub.add_parser("serve", help="migrate, prepare the stimuli and serve the study")
    serve.add_argument("--host", default=None, help="default: HOST, else 127.0.0.1")
    serve.add_argument("--port", type=int, default=None, help="default: PORT, else 8000")
    serve.add_argument("--workers", type=int, default=None, help="default: WORKERS, else 1")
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
    power.add_argument("--bundle", default=None, help="bundle JSON (default: CALIB_STIMULI's)")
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

    add_hits_parser(sub)

    args = parser.parse_args(argv)
    result: int = args.func(args)
    return result


if __name__ == "__main__":
    raise SystemExit(main())
