"""The human-model fit on pilots generated with known parameters: how often its 95 %
intervals cover them, and how long ``GET /api/admin/human-model`` takes.

    python benchmarks/human_model.py coverage [--bundle FILE] [--response threshold bernoulli]
        [--n 60] [--seeds 100] [--first-seed 0] [--before] [--gamma-sd SD] [--lapse L]
    python benchmarks/human_model.py route [--bundle FILE] [--participants 60 200]
        [--adaptive 0 200] [--repeat 3]

``coverage``: for each response (the pilot's reader: ``threshold``, the default pilot's
b > 0.5; ``bernoulli``) and each seed, :func:`app.services.analysis.simulated.simulate_estimates`
draws ``--n`` participants as the pilot command draws them (each with their own gamma
and lapse rate, the conditions balanced as the server assigns a pilot), and
:func:`planner.humanfit.fit` fits them as the route does. Reported per parameter: the
share of seeds whose 95 % interval covers the pilot's value (gamma, weight and d0 are the
bundle's belief; the lapse in the fit's terms is the pilot's mean lapse, doubled for the
threshold reader, whose lapse flips an answer where the fit's is a coin flip; tau has no
single true value under per-person gammas and is reported without a coverage), the
median interval and estimate, and the fit's time. ``--before`` fits the same data as the
fit did before tau: the Bernoulli reader (tau = 1), intervals not adjusted.
``--gamma-sd 0 --lapse L`` (the pilot command's options) gives everyone one gamma and one
lapse rate: with ``--response bernoulli``, answers drawn from the fitted family itself
(tau = 1).

``route``: a fresh SQLite database with the bundle stored and N completed debug
participants' estimates written into it (drawn by the default pilot's model), then the
route answered in process (FastAPI's test client, admin Bearer token): the first request
(the bundle parsed, the rows read, the fit), then ``--repeat`` requests with the memoised
fit dropped (the fit again, the bundle warm). With ``--adaptive A`` A of them are adaptive
participants whose three later demonstrations per robot were planned for them (stored as
``planned_demo`` rows, drawn from the bundle's other conditions' demonstrations), so each
has blocks of their own: the fit's worst case.

Without ``--bundle`` the planner's default bundle is generated (or taken from the pytest
cache, as the tests do). Prints the figures and the command.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shlex
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from app.services.analysis.human_model import blocks_of_simulated  # noqa: E402
from app.services.analysis.simulated import (  # noqa: E402
    RESPONSES,
    PilotModel,
    model_from_bundle,
    simulate_estimates,
)
from planner import humanfit  # noqa: E402
from planner.stimuli import Bundle  # noqa: E402


def load(path: str | None) -> tuple[Bundle, Path]:
    if path is None:
        from tests.support.bundle import real_bundle

        bundle_path = real_bundle(ROOT, ROOT / ".pytest_cache" / "d" / "calib-stimuli")
    else:
        bundle_path = Path(path)
    return Bundle.from_json(json.loads(bundle_path.read_text())), bundle_path


def truth_of(model: PilotModel) -> dict[str, float]:
    """The pilot's values in the fit's terms (module docstring)."""
    mean_lapse = model.lapse if model.lapse is not None else model.lapse_max / 2.0
    flips = 2.0 if model.response == "threshold" else 1.0
    return {
        "gamma": model.belief.gamma,
        "weight": model.belief.weight,
        "d0": model.belief.d0,
        "lapse": flips * mean_lapse,
    }


def coverage(
    bundle: Bundle,
    response: str,
    n: int,
    seeds: range,
    before: bool,
    changes: dict[str, Any] | None = None,
) -> dict[str, Any]:
    model = dataclasses.replace(model_from_bundle(bundle), response=response, **(changes or {}))
    truth = truth_of(model)
    fits: dict[str, list[Any]] = {"fit": [], "before": []}
    seconds: list[float] = []
    for seed in seeds:
        estimates = simulate_estimates(bundle, n, np.random.default_rng(seed), model)
        blocks = blocks_of_simulated(bundle, estimates)
        result = humanfit.fit(blocks)
        seconds.append(result.seconds)
        fits["fit"].append(result)
        if before:
            fits["before"].append(
                humanfit.fit(blocks, fixed={"tau": humanfit.BERNOULLI_TAU}, robust=False)
            )
    out: dict[str, Any] = {
        "response": response,
        "changes": changes or {},
        "n": n,
        "seeds": [seeds.start, seeds.stop],
        "truth": truth,
        "fit_seconds": {"median": statistics.median(seconds), "max": max(seconds)},
    }
    for label, results in fits.items():
        if not results:
            continue
        table = {}
        for name in humanfit.PARAMETERS["mixture"]:
            intervals = [r.parameters[name].ci95 for r in results if r.parameters[name].ci95]
            estimates_ = [r.parameters[name].estimate for r in results]
            row: dict[str, Any] = {
                "median_estimate": statistics.median(estimates_),
                "median_interval": [
                    statistics.median(i[0] for i in intervals) if intervals else None,
                    statistics.median(i[1] for i in intervals) if intervals else None,
                ],
            }
            if name in truth and intervals:
                covered = sum(lo <= truth[name] <= hi for lo, hi in intervals)
                row["covered"] = covered
                row["coverage"] = covered / len(results)
            table[name] = row
        out[label] = table
    return out


def print_coverage(result: dict[str, Any]) -> None:
    changes = "".join(f", {k} {v}" for k, v in result["changes"].items())
    print(
        f"\n{result['response']} pilot{changes}, {result['n']} participants, seeds "
        f"{result['seeds'][0]}..{result['seeds'][1] - 1}; fit with intervals "
        f"{result['fit_seconds']['median']:.2f} s median, {result['fit_seconds']['max']:.2f} s max"
    )
    for label in ("fit", "before"):
        if label not in result:
            continue
        print(f"  {'the fit' if label == 'fit' else 'before tau (tau = 1, unadjusted)'}:")
        print(f"  {'parameter':<8} {'truth':>8} {'coverage':>9} {'median estimate':>16}  interval")
        for name, row in result[label].items():
            truth = result["truth"].get(name)
            share = f"{100 * row['coverage']:.0f} %" if "coverage" in row else "-"
            lo, hi = row["median_interval"]
            interval = "-" if lo is None else f"[{lo:.4g}, {hi:.4g}]"
            print(
                f"  {name:<8} {'-' if truth is None else f'{truth:.4g}':>8} {share:>9} "
                f"{row['median_estimate']:>16.4g}  {interval}"
            )


def fill(
    database_url: str, bundle_path: Path, bundle: Bundle, n: int, n_adaptive: int, seed: int
) -> None:
    """N completed debug participants with the default pilot's estimates, the last
    ``n_adaptive`` of them adaptive with planned demonstrations of their own."""
    from datetime import UTC, datetime

    from sqlalchemy import insert, select
    from sqlalchemy.orm import Session

    from app.db import build_engine
    from app.models import Estimate, Participant, PlannedDemo, StimulusSet
    from app.services.study.stimuli import prepare
    from app.services.study.study_config import load_study_config

    config = load_study_config(None)
    prepare(database_url, bundle_path, config.data, config.hash)
    rng = np.random.default_rng(seed)
    estimates = simulate_estimates(bundle, n, rng, model_from_bundle(bundle))
    conditions: dict[str, str] = {e.participant_id: e.condition for e in estimates}
    adaptive = set(list(conditions)[n - n_adaptive :]) if n_adaptive else set()
    engine = build_engine(database_url)
    with Session(engine) as session:
        set_id = session.scalars(select(StimulusSet.id)).one()
        stamp = datetime.now(UTC)
        people = [
            {
                "public_id": f"bench-{pid}",
                "token_hash": f"{i:064d}",
                "worker_id": f"BENCH{i:06d}",
                "worker_key": f"bench{i:06d}",
                "source": "direct",
                "mode": "debug",
                "condition": "adaptive" if pid in adaptive else condition,
                "robot_order": list(bundle.robots),
                "step_index": 14,
                "status": "completed",
                "excluded": False,
                "stimulus_set_id": set_id,
                "game_seed": i,
                "consent_at": stamp,
                "created_at": stamp,
                "last_seen_at": stamp,
                "completed_at": stamp,
            }
            for i, (pid, condition) in enumerate(conditions.items())
        ]
        session.execute(insert(Participant), people)
        ids = dict(session.execute(select(Participant.public_id, Participant.id)).all())
        rows = []
        for e in estimates:
            chosen = set(e.selected)
            for index in range(len(bundle.robots[e.robot].query_points)):
                rows.append(
                    {
                        "participant_id": ids[f"bench-{e.participant_id}"],
                        "robot": e.robot,
                        "query_index": index,
                        "selected": index in chosen,
                    }
                )
        session.execute(insert(Estimate), rows)
        planned = []
        for pid in adaptive:
            for name, robot in bundle.robots.items():
                for t in range(1, len(robot.demos("belief"))):
                    other = str(rng.choice(["static", "traversal"]))
                    demo = json.loads(json.dumps(robot.demos(other)[t].to_json()))
                    planned.append(
                        {
                            "participant_id": ids[f"bench-{pid}"],
                            "robot": name,
                            "demo_index": t,
                            "status": "planned",
                            "fallback": False,
                            "config_hash": "bench",
                            "attempts": 1,
                            "demo": demo,
                            "created_at": stamp,
                        }
                    )
        if planned:
            session.execute(insert(PlannedDemo), planned)
        session.commit()
    engine.dispose()


def route(bundle: Bundle, bundle_path: Path, n: int, n_adaptive: int, repeat: int) -> dict:
    from fastapi.testclient import TestClient

    from app.config import Settings
    from app.main import create_app
    from app.migrate import upgrade
    from app.services.analysis import human_model

    work = Path(tempfile.mkdtemp(prefix=f"calib-bench-human-model-{n}-"))
    database_url = f"sqlite:///{(work / 'calib.sqlite3').as_posix()}"
    upgrade(database_url)
    fill(database_url, bundle_path, bundle, n, n_adaptive, seed=n)
    token = "bench-token-" + "3f9a1c7e5b2d4f60a8c1e3b5d7f9a2c4"
    settings = Settings(
        database_url=database_url,
        var_dir=work,
        stimuli=bundle_path,
        admin_token=token,
        admin_password="Bench-Password-" + "7c1e3b5d",
        secret_key="bench-key-" + "1b2c3d4e5f60718293a4b5c6d7e8f901",
    )
    headers = {"Authorization": f"Bearer {token}"}
    times: list[float] = []
    with TestClient(create_app(settings)) as client:
        for _ in range(1 + repeat):
            human_model._cache.clear()
            started = time.perf_counter()
            response = client.get("/api/admin/human-model?mode=debug", headers=headers)
            times.append(time.perf_counter() - started)
            response.raise_for_status()
    report = response.json()
    return {
        "participants": n,
        "adaptive": n_adaptive,
        "n_points": report["n_points"],
        "first_s": times[0],
        "again_s": statistics.median(times[1:]) if repeat else None,
        "gamma": report["parameters"]["gamma"],
        "weight": report["parameters"]["weight"],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="what", required=True)
    cov = sub.add_parser("coverage")
    cov.add_argument("--bundle", default=None)
    cov.add_argument("--response", nargs="+", choices=RESPONSES, default=list(RESPONSES))
    cov.add_argument("--n", type=int, default=60)
    cov.add_argument("--seeds", type=int, default=100)
    cov.add_argument("--first-seed", type=int, default=0)
    cov.add_argument("--before", action="store_true")
    cov.add_argument("--gamma-sd", type=float, default=None, help="the pilot's (default 0.5)")
    cov.add_argument("--lapse", type=float, default=None, help="everyone's lapse rate")
    cov.add_argument("--json", default=None, help="also write the figures to FILE")
    rt = sub.add_parser("route")
    rt.add_argument("--bundle", default=None)
    rt.add_argument("--participants", type=int, nargs="+", default=[60, 200])
    rt.add_argument("--adaptive", type=int, nargs="+", default=[0])
    rt.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args(argv)
    bundle, bundle_path = load(args.bundle)
    results: list[dict[str, Any]] = []
    if args.what == "coverage":
        seeds = range(args.first_seed, args.first_seed + args.seeds)
        for response in args.response:
            changes = {
                k: getattr(args, k) for k in ("gamma_sd", "lapse") if getattr(args, k) is not None
            }
            results.append(coverage(bundle, response, args.n, seeds, args.before, changes))
            print_coverage(results[-1])
        if args.json:
            Path(args.json).write_text(json.dumps(results, indent=2) + "\n")
    else:
        print(f"{'participants':>12} {'adaptive':>8} {'answers':>8} {'first':>8} {'again':>8}")
        for n in args.participants:
            for n_adaptive in args.adaptive:
                if n_adaptive > n:
                    continue
                r = route(bundle, bundle_path, n, n_adaptive, args.repeat)
                again = "-" if r["again_s"] is None else f"{r['again_s']:.2f} s"
                print(
                    f"{n:>12} {n_adaptive:>8} {r['n_points']:>8} {r['first_s']:>6.2f} s {again:>8}"
                )
    print("\n$ python " + shlex.join(["benchmarks/human_model.py", *(argv or sys.argv[1:])]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
