"""NLP solvers compiled to C once per machine, kept on disk and loaded in milliseconds.

CasADi's jit turns a solver's functions (cost, constraints and their
derivatives) into C. With fatrop that cuts a follower solve's time by a fifth to
a third and gives the same plans bit for bit: ``-ffp-contract=off`` forbids the
fused multiply-adds the interpreter does not do (``tests/test_solver_cache.py``
holds the plans equal). But the C compiler takes seconds per problem shape, and every
process of a worker pool needs every shape. So each solver is built once, in
a child process, into the cache directory: its library (in a directory of its own), and the solver saved
under a digest of the NLP, its options, CasADi's version, the machine and the
compiler, which every later process loads. A child takes a lock on its
digest, so two processes never build the same solver at once: the second
waits and then finds it built.

``DARRMS_SOLVER_CACHE`` names the directory (default
``$XDG_CACHE_HOME/darrms-env/solvers``, else ``~/.cache/darrms-env/solvers``).
``DARRMS_PLANNER_JIT=0`` (exactly ``0``) turns compiled solvers off; without a
C compiler, or where a build fails, the interpreted solver is used, with one
warning. The plans are the same either way.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import os
import platform
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

COMPILERS = ("gcc", "cc", "clang")
"""The C compilers tried in turn after ``$CC``, as CasADi's shell compiler and linker (POSIX)."""
FLAGS = ("-O1", "-ffp-contract=off")
"""-O1 solves as fast as -O2 here (one A/B run of 40 8-obstacle problems: 0.776 against 0.788 of the
interpreter's CPU) and compiles in two thirds of the time; no contraction keeps the plans bit for bit."""
SUFFIX = ".casadi"
_failed: set[str] = set()  # digests whose build failed in this process: not tried again


def enabled() -> bool:
    """Whether compiled solvers may be used: not turned off, and a C compiler is on the PATH."""
    return os.environ.get("DARRMS_PLANNER_JIT", "1") != "0" and _compiler_identity() is not None


def cache_dir() -> Path:
    """Where compiled solvers are kept (``DARRMS_SOLVER_CACHE``, else the user's cache), as an absolute path:
    each build's child runs in a scratch working directory, and gets this one."""
    env = os.environ.get("DARRMS_SOLVER_CACHE")
    if env:
        return Path(env).expanduser().absolute()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return (Path(base) / "darrms-env" / "solvers").absolute()


def jit_options(directory: Path) -> dict[str, Any]:
    """The options that make ``nlpsol`` compile its functions into a library kept in ``directory``.

    A saved solver links to that library (``jit_serialize="link"``), so
    loading it only maps a file no one writes again: with the binary
    embedded instead, every process that loaded it rewrote it in place, at
    one fixed temporary path, under the feet of the others.
    """
    found = _compiler()
    compiler = found[0] if found else COMPILERS[0]
    return {
        "jit": True,
        "compiler": "shell",
        "jit_serialize": "link",
        "jit_name": "darrms_jit_",  # its C source, removed once compiled
        "jit_options": {
            "compiler": compiler,
            "linker": compiler,
            "flags": list(FLAGS),
            "verbose": False,
            "directory": os.path.join(str(directory), ""),
            "cleanup": False,  # keep the library (its object files are removed by compile_and_store)
        },
    }


def digest(nlp: dict[str, Any], opts: dict[str, Any]) -> str:
    """What a compiled solver depends on: the NLP's expressions, its options, CasADi, the machine, the compiler."""
    import casadi as ca

    fn = ca.Function("nlp", [nlp["x"], nlp["p"]], [nlp["f"], nlp["g"]])
    h = hashlib.sha256(fn.serialize().encode())
    meta = [ca.__version__, platform.machine(), sys.platform, _compiler_identity(), json.dumps(opts, sort_keys=True)]
    h.update(json.dumps(meta + [jit_options(cache_dir())], sort_keys=True).encode())
    return h.hexdigest()[:32]


def load(key: str) -> Any | None:
    """The compiled solver stored under ``key``, or ``None`` if there is none (or it does not load)."""
    import casadi as ca

    path = cache_dir() / f"{key}{SUFFIX}"
    if not path.is_file():
        return None
    _prune_placeholders(path.parent)
    try:
        return ca.Function.load(str(path))
    except Exception:  # noqa: BLE001 - a truncated or foreign file is removed, to be rebuilt, never fatal
        path.unlink(missing_ok=True)
        return None


def build(jobs: Sequence[tuple[str, list[str]]]) -> None:
    """Run the child commands of the missing solvers, ``(digest, argv)`` each, side by side (one per core).

    Each child calls :func:`compile_and_store`. Failed builds are warned of
    once, together, and not tried again in this process; their callers use
    the interpreted solver. A cache directory that cannot be written to is
    found before any child starts.
    """
    directory = cache_dir()
    todo = [(k, argv) for k, argv in jobs if k not in _failed and not (directory / f"{k}{SUFFIX}").is_file()]
    if not todo:
        return
    try:
        directory.mkdir(parents=True, exist_ok=True)
        writable = os.access(directory, os.W_OK)
    except OSError:
        writable = False
    if not writable:
        _failed.update(k for k, _ in todo)
        warnings.warn(
            f"the planner uses its interpreted solver: its cache directory {directory} cannot be written to "
            "(DARRMS_SOLVER_CACHE names another)",
            stacklevel=2,
        )
        return
    # A first run pauses here for tens of seconds: say why. A second process waits on the first's locks.
    print(f"darrms: compiling {len(todo)} planner solver(s) to C, once per machine, into {directory}", file=sys.stderr)
    with ThreadPoolExecutor(max(1, min(len(todo), os.cpu_count() or 1))) as pool:
        errors = [(key, err) for key, err in pool.map(lambda job: (job[0], _run_child(job[1])), todo) if err]
    if errors:
        _failed.update(k for k, _ in errors)
        warnings.warn(
            f"the planner uses its interpreted solver for {len(errors)} of {len(todo)} problem shape(s): "
            f"compiling to C failed ({errors[0][1]})",
            stacklevel=2,
        )


def compile_and_store(key: str, name: str, backend: str, nlp: dict[str, Any], opts: dict[str, Any]) -> None:
    """Build the jit solver and store it under ``key`` (in a child process: see :func:`build`)."""
    import casadi as ca

    directory = cache_dir()
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / f"{key}{SUFFIX}"
    # Its library is built in a directory of its own: removing the object files there cannot
    # catch another process's build of another shape between its compile and its link.
    home = directory / key
    with _locked(directory / f"{key}.lock"):
        if path.is_file():
            return  # another process built it while this one waited
        home.mkdir(exist_ok=True)
        earlier = set(home.glob("*.so"))  # of a build whose solver file was lost: nothing links to them now
        solver = ca.nlpsol(name, backend, nlp, {**opts, **jit_options(home)})
        partial = directory / f"{key}.{os.getpid()}.part"
        solver.save(str(partial))
        for leftover in [*home.glob("*.o"), *earlier]:
            leftover.unlink()
        os.replace(partial, path)  # atomic: a reader sees the whole file or none


def child_env() -> dict[str, str]:
    """A build child's environment: the parent's cache directory, made absolute, and the parent's copy of the code.

    The child starts in a scratch directory, where ``import policies`` would
    find an installed copy instead of the checkout the parent runs (another
    version, perhaps: one that builds another digest, or into another layout).
    """
    root = str(Path(__file__).resolve().parents[2])  # the directory that holds the policies package
    path = os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH", "")) if p)
    return {**os.environ, "DARRMS_SOLVER_CACHE": str(cache_dir()), "PYTHONPATH": path}


def _run_child(argv: list[str]) -> str | None:
    """Run one build in a temporary working directory; ``None``, or why it failed."""
    with tempfile.TemporaryDirectory(prefix="darrms-jit-") as work:
        done = subprocess.run(argv, cwd=work, env=child_env(), capture_output=True, text=True, check=False)
    if done.returncode == 0:
        return None
    tail = (done.stderr or done.stdout).strip().splitlines()[-1:] or [f"exit status {done.returncode}"]
    return tail[0]


@contextlib.contextmanager
def _locked(path: Path) -> Iterator[None]:
    """An exclusive lock on ``path`` where the OS has ``fcntl`` (elsewhere two builds may race, harmlessly)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - Windows
        yield
        return
    with open(path, "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


@functools.cache
def _prune_placeholders(directory: Path) -> None:
    """Remove the empty source-name placeholders left a day ago or more (once per process).

    A loaded solver reserves a name for its C source beside its library
    and frees it when unloaded; a worker killed at the end of a run never
    does."""
    stale = time.time() - 86400.0
    for f in [*directory.glob("darrms_jit_*.c"), *directory.glob("*/darrms_jit_*.c")]:
        with contextlib.suppress(OSError):
            st = f.stat()
            if st.st_size == 0 and st.st_mtime < stale:
                f.unlink()


@functools.lru_cache(maxsize=1)
def _compiler() -> tuple[str, str] | None:
    """The first working C compiler command, ``$CC`` first, and its first ``--version`` line; ``None`` if none works.

    Not gcc alone: a machine with only clang (macOS's ``cc``) compiles the same C. ``$CC`` may carry
    arguments (``ccache gcc``): CasADi runs the command as a shell line."""
    cc = os.environ.get("CC", "").strip()
    for command in ([cc] if cc else []) + list(COMPILERS):
        identity = _version_line(command)
        if identity is not None:
            return command, identity
        if command == cc:
            warnings.warn(
                f"$CC = {cc!r} does not run ({cc} --version failed); trying {', '.join(COMPILERS)}", stacklevel=2
            )
    return None


def _version_line(command: str) -> str | None:
    """The first line ``command --version`` prints, or ``None`` if it does not run."""
    try:
        argv = shlex.split(command)
    except ValueError:
        return None
    if not argv or shutil.which(argv[0]) is None:
        return None
    try:
        out = subprocess.run([*argv, "--version"], capture_output=True, text=True, check=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return None
    return (out.stdout.strip().splitlines() or ["unknown"])[0]


def _compiler_identity() -> str | None:
    """The compiler's first ``--version`` line (a part of every digest), or ``None`` if there is none."""
    found = _compiler()
    return None if found is None else found[1]
