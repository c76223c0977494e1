"""``--ray``: the heavy runs on a (local) Ray cluster give the local process pool's results."""

from __future__ import annotations

import json
import subprocess
import sys
import types
from collections.abc import Iterator
from concurrent.futures import FIRST_COMPLETED, as_completed, wait
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from planner.cli import build_parser, main
from planner.parallel import RAY_LOCAL, RAY_MISSING, RayExecutor, executor, uses_pool
from planner.reachability import _pr2_columns, cache_dir, compute_ground_truth, grid_axes
from planner.robot import load_robot
from planner.tune import tune
from tests.planner.test_simulation import reduced_config
from tests.planner.test_tune import small_base
from tests.support.requirements import require_module

ROOT = Path(__file__).resolve().parents[2]


def untimed(data: Any) -> Any:
    """The results without what differs between any two runs: timings and the command."""
    if isinstance(data, dict):
        return {k: untimed(v) for k, v in data.items() if "seconds" not in k and k != "command"}
    if isinstance(data, list):
        return [untimed(v) for v in data]
    return data


@pytest.fixture(scope="module")
def ray_session() -> Iterator[Any]:
    """One local Ray session for the module (its start costs about 10 s)."""
    ray = require_module("ray")
    ray.init(num_cpus=2, include_dashboard=False)
    yield ray
    ray.shutdown()


def test_the_flag_and_the_choice_of_executor() -> None:
    parser = build_parser()
    for command in ("generate --out x", "simulate", "tune", "sensitivity", "exact"):
        assert parser.parse_args(command.split()).ray is None
        assert parser.parse_args([*command.split(), "--ray"]).ray == RAY_LOCAL
        assert parser.parse_args([*command.split(), "--ray", "auto"]).ray == "auto"
    assert not uses_pool(1, None, 5) and uses_pool(2, None, 5) and uses_pool(1, "auto", 5)
    assert not uses_pool(2, "auto", 1)
    with executor(2) as pool:  # without --ray: today's pool
        assert type(pool).__name__ == "ProcessPoolExecutor"


def test_the_ray_executor_is_a_pool_for_the_call_sites(
    ray_session: Any, planner_cache: Path
) -> None:
    with executor(2, RAY_LOCAL) as pool:
        # bundle.py: submit + wait(FIRST_COMPLETED); simulation.py: submit + as_completed
        futures = {pool.submit(abs, -i): i for i in range(4)}
        pending, got = set(futures), {}
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            got.update({futures[f]: f.result() for f in done})
        assert got == {i: i for i in range(4)}
        assert sorted(f.result() for f in as_completed([pool.submit(abs, -5)])) == [5]
        assert list(pool.map(abs, [-1, -2, -3])) == [1, 2, 3]  # reachability.py, exact.py
        # the workers' cache directory is this process's, absolute (CALIB_CACHE_DIR)
        assert pool.submit(cache_dir).result() == planner_cache.absolute()


def test_ground_truth_on_ray_is_the_local_pools(ray_session: Any) -> None:
    # robot A's ground truth is in closed form (no pool): the same arrays with --ray
    robot = load_robot("A")
    local = compute_ground_truth(robot, 0.02, workers=2)
    on_ray = compute_ground_truth(robot, 0.02, workers=2, ray=RAY_LOCAL)
    for field in ("xs", "ys", "reachable", "q_ik"):
        np.testing.assert_array_equal(getattr(local, field), getattr(on_ray, field))
    # the PR2's column scans (the pool's jobs), two cells each, through both executors
    pr2 = load_robot("C")
    xs, ys = grid_axes(pr2, 0.1)
    jobs = [(str(pr2.path), xs[i : i + 1], ys[5:7]) for i in (8, 9)]
    with executor(2) as pool:
        want = list(pool.map(_pr2_columns, jobs))
    with executor(2, RAY_LOCAL) as pool:
        assert isinstance(pool, RayExecutor)
        got = list(pool.map(_pr2_columns, jobs))
    assert any(r.any() for r, _ in want)  # the cells hold reachable ones
    for (r1, q1), (r2, q2) in zip(want, got, strict=True):
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(q1, q2)


def test_simulate_on_ray_writes_the_local_pools_json(ray_session: Any, tmp_path: Path) -> None:
    cfg_path = tmp_path / "config.json"
    cfg_path.write_text(json.dumps(reduced_config().to_dict()))
    args = "simulate --robots A --methods traversal --max-demos 2 --seeds 12 --workers 2 --quiet"
    out: dict[str, Any] = {}
    for name, extra in (("local", []), ("ray", ["--ray"])):
        path = tmp_path / f"{name}.json"
        assert main([*args.split(), "--config", str(cfg_path), "--json", str(path), *extra]) == 0
        out[name] = untimed(json.loads(path.read_text()))
    assert out["ray"] == out["local"]
    assert out["ray"]["robots"]["A"]["traversal"]["n_seeds"] == 12


def test_tune_grid_on_ray_gives_the_local_pools_records(ray_session: Any, tmp_path: Path) -> None:
    base = small_base()
    grid = {"remp.alpha": [0.5, 2.0], "remp.beta": [5.0], "remp.lam": [1.0]}
    drop = ("seconds",)

    def records(directory: Path, ray: str | None) -> list[dict[str, Any]]:
        _, recs = tune(base, grid, directory, ["A"], workers=2, ray=ray)
        return [{k: v for k, v in r.items() if k not in drop} for r in recs]

    on_ray = records(tmp_path / "ray", RAY_LOCAL)
    assert on_ray == records(tmp_path / "local", None)
    assert len(on_ray) == 2 and all(r["objective"] is not None for r in on_ray)


def test_ray_missing_is_one_line_and_a_nonzero_exit() -> None:
    shim = (
        "import sys; sys.modules['ray'] = None\n"  # `import ray` fails as if not installed
        "from planner.cli import main\n"
        "sys.exit(main(['simulate', '--robots', 'A', '--seeds', '1', '--ray']))\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", shim], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert done.returncode != 0
    assert done.stderr.strip().splitlines() == [f"error: {RAY_MISSING}"]
    assert "Traceback" not in done.stderr and done.stdout == ""


def test_ray_missing_in_the_library_is_a_planner_error(monkeypatch: pytest.MonkeyPatch) -> None:
    from planner import PlannerError
    from planner.simulation import simulate

    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(PlannerError, match="--ray needs Ray"):
        simulate(reduced_config(), robots=["A"], methods=["traversal"], n_seeds=12, ray="auto")


def test_adaptive_simulate_on_ray_writes_the_local_pools_json(
    ray_session: Any, tmp_path: Path
) -> None:
    from tests.planner.test_adaptive import small_config

    cfg_path = tmp_path / "config.json"
    cfg_path.write_text(json.dumps(small_config().to_dict()))
    argv = "simulate adaptive --robots A --cases control --max-demos 2 --seeds 2 --fit gamma"
    out: dict[str, Any] = {}
    for name, extra in (("local", []), ("ray", ["--ray"])):
        path = tmp_path / f"{name}.json"
        args = [*argv.split(), "--workers", "2", "--config", str(cfg_path), "--quiet"]
        assert main([*args, "--json", str(path), *extra]) == 0
        out[name] = untimed(json.loads(path.read_text()))
    assert out["ray"] == out["local"]


def test_no_cluster_at_the_address_is_one_line_and_a_nonzero_exit(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    def init(address: str | None = None) -> None:  # what ray.init says with no cluster there
        raise ConnectionError("Could not find any running Ray instance.")

    fake = types.SimpleNamespace(is_initialized=lambda: False, init=init)
    monkeypatch.setitem(sys.modules, "ray", fake)
    argv = ["simulate", "--robots", "A", "--methods", "traversal", "--seeds", "12", "--quiet"]
    assert main([*argv, "--ray", "auto"]) == 1
    err = capsys.readouterr().err
    assert err == "error: --ray auto: Could not find any running Ray instance.\n"
