"""Where the planner's heavy runs execute: a local process pool, or a Ray cluster.

:func:`executor` is the one place that decides. Without Ray it is today's
``concurrent.futures.ProcessPoolExecutor`` of ``workers`` processes. With ``ray`` set
(``--ray [ADDRESS]`` on the command line) it is a :class:`RayExecutor`, which has the
same ``submit``/``map`` interface: every ``submit`` is one Ray task (``ray.remote``, one
CPU) and returns the ``concurrent.futures.Future`` Ray gives for its result
(``ObjectRef.future()``), so ``wait``, ``as_completed`` and ``Executor.map`` work on it
unchanged. Every task is a pure function of its arguments, so the results are the same
on either, for the same seeds.

``ray`` is :data:`RAY_LOCAL` (``--ray`` alone: ``ray.init()``, which joins the cluster
of ``RAY_ADDRESS`` or the one last started here with ``ray start``, and otherwise starts a
local cluster for the process) or an address passed to ``ray.init(address=...)``:
``auto`` (the cluster this machine belongs to), ``host:6379`` or ``ray://host:10001``
(Ray Client). Ray is joined
once per process (a session already started, as in the tests, is used as it is) and left
at exit. On Ray the cluster's CPUs bound how many tasks run at once; ``workers`` does not.

The workers import ``planner`` themselves (it must be installed on every node, or the
driver's working directory must hold it, which Ray puts on a local worker's path). They
get the driver's cache directory (:func:`planner.reachability.cache_dir`, made absolute)
as ``CALIB_CACHE_DIR`` through the tasks' ``runtime_env``: on one machine that is the
same directory; on a cluster the same path on each node, shared only if it is on a shared
filesystem (otherwise a worker that needs a ground truth computes it and caches it there).
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from typing import Any

from planner import PlannerError

RAY_LOCAL = "local"  # --ray without an address: ray.init(), Ray's default (see above)
RAY_MISSING = "--ray needs Ray: pip install 'calib[ray]'"


class RayMissingError(PlannerError):
    """``--ray`` asked for without Ray installed."""


def add_ray_argument(parser: argparse.ArgumentParser) -> None:
    """``--ray [ADDRESS]`` on a subcommand (``args.ray``: None, RAY_LOCAL or the address)."""
    parser.add_argument(
        "--ray",
        nargs="?",
        const=RAY_LOCAL,
        default=None,
        metavar="ADDRESS",
        help="run on Ray: a local cluster, or the one at ADDRESS (auto, host:6379, "
        "ray://host:10001); needs the 'ray' extra",
    )


def _ray() -> Any:
    try:
        import ray
    except ImportError:
        raise RayMissingError(RAY_MISSING) from None
    return ray


def check_ray(ray: str | None) -> None:
    """Fail early (before any work) when ``ray`` is set and Ray is not installed."""
    if ray is not None:
        _ray()


def uses_pool(workers: int, ray: str | None, n_jobs: int = 2) -> bool:
    """Whether ``n_jobs`` jobs go to :func:`executor` (otherwise they run in this process)."""
    return n_jobs > 1 and (ray is not None or workers > 1)


def _call(fn: Callable[..., Any], args: tuple[Any, ...], kwargs: dict[str, Any]) -> Any:
    """One job in a Ray worker (any picklable callable: functions, builtins, partials)."""
    return fn(*args, **kwargs)


class RayExecutor(Executor):
    """``submit``/``map`` on a Ray cluster; each call is a one-CPU Ray task."""

    def __init__(self, address: str = RAY_LOCAL) -> None:
        from planner.reachability import cache_dir

        self._ray = _ray()
        if not self._ray.is_initialized():
            try:
                if address == RAY_LOCAL:
                    self._ray.init()
                else:
                    self._ray.init(address=address)
            except (ConnectionError, ValueError, RuntimeError) as exc:  # no cluster there
                raise PlannerError(f"--ray {address}: {exc}") from None
        env = {"env_vars": {"CALIB_CACHE_DIR": str(cache_dir().absolute())}}
        self._task = self._ray.remote(_call).options(num_cpus=1, runtime_env=env)

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Future[Any]:
        return self._task.remote(fn, args, kwargs).future()

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        # The Ray session outlives the executor: joining a cluster costs seconds, and a
        # run opens several executors (the PR2's ground truth alone, two or more).
        return None


def executor(workers: int, ray: str | None = None) -> Executor:
    """A local pool of ``workers`` processes, or a Ray executor when ``ray`` is set."""
    if ray is None:
        return ProcessPoolExecutor(max_workers=workers)
    return RayExecutor(ray)
