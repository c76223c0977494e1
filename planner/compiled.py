"""REMP's NLP functions compiled to machine code, cached on disk.

Ipopt asks the NLP for its objective, constraints and their first and second derivatives
at every iteration. CasADi evaluates them in its virtual machine; the same algorithm
generated as C and compiled with ``-O1`` runs two to three times faster (the Lagrangian's
Hessian, the larger part of a belief-cost solve's time, most of all), so a whole solve
takes about two thirds of the time. The compiled code performs the same floating-point
operations in the same order (``-ffp-contract=off``: no fused multiply-adds), so a solve
gives the same iterates and the same solution to the last bit, which :func:`verify`
checks before a library is used.

A library is keyed by :func:`key`: a hash of the NLP's expressions (CasADi's serialised
function of the decision variables and parameters to the objective and constraints), the
CasADi version, the compiler flags and the kind of machine. It lives in
``<cache>/nlp/<key>.so`` beside the ground-truth cache, is written under a lock by one
process at a time and moved into place whole, so a reader never sees half a library; its
SHA-256 is recorded beside it (``<key>.sha256``) and checked before it is loaded.
Compiling takes a while (A and B about 20 s, the PR2's base NLP about 45 s, 1 GB of
memory for gcc), which is why it happens on request (``python -m planner compile``) or
in the background of a long-lived process (the study server's live planners), never in
the way of a solve.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

FLAGS = ("-O1", "-ffp-contract=off", "-fPIC", "-shared")
FUNCTIONS = ("nlp_f", "nlp_g", "nlp_grad_f", "nlp_jac_g", "nlp_hess_l")  # what Ipopt calls
# what an nlpsol loaded from a library looks for (CasADi's own generate_dependencies set)
LIBRARY_FUNCTIONS = ("nlp", "nlp_f", "nlp_g", "nlp_grad", "nlp_grad_f", "nlp_jac_g", "nlp_hess_l")
STALE_TMP_S = 3600.0  # a compile's scratch directory older than this was abandoned


class CompileError(RuntimeError):
    """The NLP could not be compiled, or its library does not compute what CasADi does."""


def compiler() -> str | None:
    """The C compiler: ``$CC``, else ``cc`` on the PATH; None when there is none."""
    name = os.environ.get("CC", "cc")
    return shutil.which(name)


def key(nlp: dict[str, Any]) -> str:
    """The library's name for ``nlp`` (``x``, ``p``, ``f``, ``g``): 24 hex digits."""
    function = ca.Function("nlp", [nlp["x"], nlp["p"]], [nlp["f"], nlp["g"]])
    digest = hashlib.sha256()
    digest.update(function.serialize().encode())
    where = f"{sys.platform} {platform.machine()}"  # a library runs on its own kind of machine
    digest.update(f"|casadi {ca.CasadiMeta.version()}|{' '.join(FLAGS)}|{where}".encode())
    return digest.hexdigest()[:24]


def directory_of(cache_dir: Path | str) -> Path:
    return Path(cache_dir) / "nlp"


def library(cache_dir: Path | str, nlp: dict[str, Any]) -> Path:
    """Where ``nlp``'s library is (or would be) under ``cache_dir``."""
    return directory_of(cache_dir) / f"{key(nlp)}.so"


@contextlib.contextmanager
def _locked(path: Path) -> Iterator[None]:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def _clean_stale(directory: Path) -> None:
    now = time.time()
    for scratch in directory.glob("build-*"):
        with contextlib.suppress(OSError):
            if now - scratch.stat().st_mtime > STALE_TMP_S:
                shutil.rmtree(scratch, ignore_errors=True)


def _digest_path(path: Path) -> Path:
    return path.with_suffix(".sha256")


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def intact(path: Path) -> bool:
    """Whether the library at ``path`` is the file that was compiled: its SHA-256 is the
    one recorded beside it. Loading a damaged shared library can crash the process (a file
    cut short is mapped past its end), so nothing is loaded without this."""
    try:
        return _digest_path(path).read_text().strip() == _digest(path)
    except OSError:
        return False


def build(solver: Any, nlp: dict[str, Any], cache_dir: Path | str) -> tuple[Path, float]:
    """Compile the NLP functions of ``solver`` (an ``nlpsol`` of ``nlp``) into the cache:
    the library's path and the seconds spent (0 when another process had built it). A
    library that is not :func:`intact` is compiled again (into a new file: a process that
    has the old one loaded keeps it)."""
    target = library(cache_dir, nlp)
    if intact(target):
        return target, 0.0
    cc = compiler()
    if cc is None:
        raise CompileError("no C compiler (set CC, or install gcc)")
    started = time.perf_counter()
    with _locked(target.with_suffix(".lock")):
        if intact(target):  # built by another process while this one waited
            return target, 0.0
        _clean_stale(target.parent)
        scratch = Path(tempfile.mkdtemp(prefix="build-", dir=target.parent))
        try:
            generator = ca.CodeGenerator("nlp.c")
            for name in LIBRARY_FUNCTIONS:
                generator.add(solver.oracle() if name == "nlp" else solver.get_function(name))
            source = Path(generator.generate(f"{scratch}/"))
            built = scratch / target.name
            nice = [n, "-n", "10"] if (n := shutil.which("nice")) else []  # serving comes first
            proc = subprocess.run(
                [*nice, cc, *FLAGS, str(source), "-o", str(built), "-lm"],
                capture_output=True,
                text=True,
            )
            if proc.returncode != 0:
                raise CompileError(
                    f"{Path(cc).name} exited with {proc.returncode}: {proc.stderr.strip()[-400:]}"
                )
            digest = scratch / "digest"
            digest.write_text(_digest(built) + "\n")
            os.replace(digest, _digest_path(target))  # the digest first: a reader that
            os.replace(built, target)  # sees the library then finds it intact
        finally:
            shutil.rmtree(scratch, ignore_errors=True)
    return target, time.perf_counter() - started


def verify(path: Path, solver: Any, n_points: int = 3, seed: int = 0) -> None:
    """Raise :class:`CompileError` unless every function of the library at ``path`` gives
    exactly what ``solver``'s own (CasADi's virtual machine) gives, at ``n_points`` random
    inputs."""
    if not _digest_path(path).exists():
        raise CompileError(
            f"{path.name}: no checksum recorded beside it ({_digest_path(path).name})"
        )
    if not intact(path):
        raise CompileError(f"{path.name}: damaged (its SHA-256 is not the one recorded)")
    rng = np.random.default_rng(seed)
    for name in FUNCTIONS:
        try:
            compiled = ca.external(name, str(path))
        except RuntimeError as exc:
            raise CompileError(f"{path.name}: cannot load {name}: {exc}") from exc
        reference = solver.get_function(name)
        if compiled.n_in() != reference.n_in() or compiled.n_out() != reference.n_out():
            raise CompileError(f"{path.name}: {name} has another signature")
        for _ in range(n_points):
            args = []
            for i in range(reference.n_in()):
                sparsity = reference.sparsity_in(i)
                if sparsity.size1() != compiled.sparsity_in(i).size1():
                    raise CompileError(f"{path.name}: {name} input {i} has another shape")
                args.append(ca.DM(sparsity, rng.uniform(-1.0, 1.0, sparsity.nnz())))
            for a, b in zip(compiled.call(args), reference.call(args), strict=True):
                if a.sparsity() != b.sparsity():
                    raise CompileError(f"{path.name}: {name} has another sparsity")
                x, y = np.asarray(a.nonzeros()), np.asarray(b.nonzeros())
                same = (x == y) | (np.isnan(x) & np.isnan(y))
                if not same.all():
                    worst = float(np.nanmax(np.abs(x - y)))
                    raise CompileError(
                        f"{path.name}: {name} differs from CasADi's by up to {worst:.3g}"
                    )
