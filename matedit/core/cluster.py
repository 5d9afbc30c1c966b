"""The Dask cluster a command runs its tasks on (DESIGN.md section 10).

Without ``--workers`` or ``--scheduler`` (and without ``$MATEDIT_SCHEDULER``) nothing here runs and Dask is
never imported: every command renders in-process as before. With one of them, :func:`open_cluster` gives a
:class:`Cluster`:

- ``--workers N``: a local cluster of ``N`` worker *processes* (``LocalCluster(processes=True)``) of
  ``threads_per_worker`` threads each (default 1);
- ``--scheduler ADDRESS`` (or ``$MATEDIT_SCHEDULER``): an existing scheduler, e.g. ``tcp://host:8786``,
  started with ``dask scheduler`` and fed by ``dask worker tcp://host:8786 --nthreads 1`` on other hosts.
  An address that does not answer within ``connect_timeout_s`` is a :class:`UserError`; so is a scheduler
  that has no worker after that long.

**Versions.** Every worker must run the same matedit code and the same Mitsuba and Dr.Jit, or its passes
would not be the client's (a different integrator draws different paths). :func:`version_fingerprint` is
matedit's version, a hash of the source of its packages (``matedit``, ``reference``, ``approx``, ``edit``),
Mitsuba's, Dr.Jit's and Python's versions. :func:`open_cluster` compares every worker's with the client's
and refuses a mismatch, naming the worker and what differs; each task checks it again on its worker
(:meth:`Cluster.submit`), so a worker that joins later with other code fails its task with the same message
instead of returning a wrong image.

**Threads.** Each worker process sets Dr.Jit's thread pool to its Dask thread count
(``dr.set_thread_count``) before its first task: two single-threaded workers are two threads, not two
pools of all cores. (Dr.Jit's LLVM backend renders the same pixels whatever the thread count; the
cluster's reference passes rely on it and ``tests/test_distributed.py`` checks it.)

**Progress** is one bar of tasks done / total (:meth:`Cluster.as_completed`). An interrupted client
(Ctrl-C) cancels the tasks it submitted before the interrupt propagates.

Dask is an optional extra (``pip install .[distributed]``); it is imported by :func:`open_cluster` and
nowhere else, so a missing Dask is a :class:`UserError` saying what to install only when it is asked for.
"""
from __future__ import annotations

import contextlib
import contextvars
import functools
import hashlib
import importlib
import importlib.metadata
import logging
import os
import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import drjit as dr
from tqdm import tqdm

from matedit import __version__

from .errors import UserError
from .settings import need, need_finite

__all__ = ["SCHEDULER_ENV", "ClusterSettings", "Cluster", "cluster_settings", "open_cluster", "active_cluster",
           "version_fingerprint", "version_mismatch"]

#: Environment variable with a scheduler address (``--scheduler`` overrides it).
SCHEDULER_ENV = "MATEDIT_SCHEDULER"
#: The packages whose source :func:`version_fingerprint` hashes.
_PACKAGES = ("matedit", "reference", "approx", "edit")
_ROOT = Path(__file__).resolve().parents[2]          # the folder holding the packages
_ACTIVE: contextvars.ContextVar = contextvars.ContextVar("matedit_cluster", default=None)


@dataclass(frozen=True)
class ClusterSettings:
    """Where tasks run.

    Attributes
    ----------
    workers : int or None
        Worker processes of a local cluster (``--workers``); None with a scheduler.
    scheduler : str or None
        Address of an existing scheduler (``--scheduler`` or ``$MATEDIT_SCHEDULER``); None for a local cluster.
    threads_per_worker : int
        Threads of each local worker (default 1; Dr.Jit's pool is set to the same).
    connect_timeout_s : float
        How long to wait for a scheduler to answer and to have a worker (default 10 s).
    """
    workers: int | None = None
    scheduler: str | None = None
    threads_per_worker: int = 1
    connect_timeout_s: float = 10.0

    def validate(self) -> "ClusterSettings":
        need((self.workers is None) != (self.scheduler is None), "--workers/--scheduler",
             "give either a number of local workers or a scheduler address, not both (and not neither)",
             "pass --workers N for a local cluster, or --scheduler ADDRESS for an existing one")
        need(self.workers is None or (isinstance(self.workers, int) and self.workers >= 1),
             f"--workers {self.workers}", "a local cluster needs at least one worker", "use --workers 1 or more")
        need(self.scheduler is None or bool(str(self.scheduler).strip()), "--scheduler",
             "the scheduler address is empty", "give it as tcp://HOST:PORT (dask scheduler prints it)")
        need(isinstance(self.threads_per_worker, int) and self.threads_per_worker >= 1,
             f"threads_per_worker={self.threads_per_worker}", "a worker needs at least one thread", "use 1 or more")
        need_finite(self.connect_timeout_s, "connect_timeout_s", "give a positive number of seconds", lo=0,
                    lo_open=True)
        return self

    def describe(self) -> str:
        if self.scheduler is not None:
            return f"the Dask scheduler at {self.scheduler}"
        return f"a local Dask cluster of {self.workers} worker process(es) x {self.threads_per_worker} thread(s)"


def cluster_settings(workers: int | None = None, scheduler: str | None = None, **kw) -> ClusterSettings | None:
    """The :class:`ClusterSettings` of the command-line options, or None to run in-process.

    ``scheduler`` defaults to ``$MATEDIT_SCHEDULER``; ``workers`` wins over the environment variable (a local
    cluster asked for on the command line is what the user wants now)."""
    if scheduler is None and workers is None:
        scheduler = os.environ.get(SCHEDULER_ENV) or None
    if workers is None and scheduler is None:
        return None
    return ClusterSettings(workers=workers, scheduler=scheduler, **kw).validate()


@functools.lru_cache(maxsize=1)
def version_fingerprint() -> dict:
    """What must be equal on the client and every worker: matedit's version and a hash of its source,
    Mitsuba's, Dr.Jit's and Python's versions (read from package metadata: importing neither renderer)."""
    h = hashlib.sha256(b"matedit-source")
    for package in _PACKAGES:
        for path in sorted((_ROOT / package).rglob("*.py")):
            h.update(path.relative_to(_ROOT).as_posix().encode())
            h.update(path.read_bytes())

    def dist(name):
        try:
            return importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            return "not installed"
    return {"matedit": __version__, "source": h.hexdigest()[:16], "mitsuba": dist("mitsuba"),
            "drjit": dist("drjit"), "python": platform.python_version()}


def version_mismatch(worker: dict, client: dict) -> str | None:
    """What differs between a worker's :func:`version_fingerprint` and the client's, or None."""
    diff = [f"{k} {worker.get(k)} (client: {client[k]})" for k in client if worker.get(k) != client[k]]
    return ", ".join(diff) or None


def _mismatch_error(where: str, problem: str) -> UserError:
    return UserError(where, f"runs other code than this client: {problem}",
                     "install the same matedit checkout and the same mitsuba/drjit versions on every worker "
                     "(pip install .[distributed] from the same commit), then restart the workers")


# --- on the worker -------------------------------------------------------------------------------------
_WORKER_READY: dict = {}


def _on_worker(fingerprint: dict, fn, args, kwargs):
    """A task's body on its worker: check the code is the client's, size Dr.Jit's pool once, run ``fn``."""
    distributed = sys.modules.get("distributed")
    worker = distributed.get_worker() if distributed is not None else None
    name = getattr(worker, "address", "this worker")
    problem = version_mismatch(version_fingerprint(), fingerprint)
    if problem is not None:
        raise _mismatch_error(f"worker {name}", problem)
    if not _WORKER_READY:
        state = getattr(worker, "state", worker)
        threads = int(getattr(state, "nthreads", 0) or 0)
        if threads > 0:
            dr.set_thread_count(threads)
        _WORKER_READY["threads"] = threads
    return fn(*args, **kwargs)


def _identity(data):
    return data


def _worker_fingerprint() -> dict:
    return version_fingerprint()


# --- the client ----------------------------------------------------------------------------------------
class Cluster:
    """A connected Dask client and, for ``--workers``, the local cluster it owns (:func:`open_cluster`)."""

    def __init__(self, client, settings: ClusterSettings, local=None):
        self.client, self.settings, self._local = client, settings, local
        self.fingerprint = version_fingerprint()

    @property
    def workers(self) -> dict:
        """Worker address -> its thread count, as the scheduler sees them now."""
        return {a: w.get("nthreads", 1) for a, w in self.client.scheduler_info()["workers"].items()}

    def describe(self) -> str:
        return f"{self.settings.describe()} ({len(self.workers)} worker(s) connected)"

    def submit(self, fn, *args, key: str | None = None, **kwargs):
        """Run ``fn(*args, **kwargs)`` as one task (after the worker-side version check); returns its future.

        ``fn`` and its arguments are pickled (cloudpickle) to the worker; a future from :meth:`share` in
        ``args`` arrives as its value. Tasks are not pure: each call is its own task (``key`` names it)."""
        extra = {"key": key} if key is not None else {"pure": False}
        return self.client.submit(_on_worker, self.fingerprint, fn, args, kwargs, **extra)

    def share(self, data, key: str):
        """Send ``data`` to the cluster once, as the result of a task named ``key``; tasks given the returned
        future read it where they run (the scheduler moves it between workers).

        A task rather than ``client.scatter``: scattered data lives only on the workers that hold it, and is
        lost with them, cancelling every task that needs it; a task's result is computed again from its
        spec, which the scheduler keeps, when the worker that held it dies."""
        return self.client.submit(_identity, data, key=key, pure=True)

    def as_completed(self, futures, *, label: str, progress: bool = True):
        """Yield ``(index, result)`` of ``futures`` as each finishes, with a bar of tasks done / total.

        A failed task raises its error here (a :class:`UserError` from a worker is the user's error). On
        any exit before the end -- the error, Ctrl-C, the caller breaking off -- the tasks still pending
        are cancelled. ``futures`` is a list this call owns: each entry is set to None once its result is
        yielded, so that the cluster frees the result's memory (passes of a large render add up)."""
        distributed = _import_distributed()
        index = {f.key: i for i, f in enumerate(futures)}
        bar = tqdm(total=len(futures), unit="task", file=sys.stderr, disable=not progress, leave=False,
                   desc=f"{label} ({len(self.workers)} workers)")
        try:
            with bar:
                finished = distributed.as_completed(list(futures), loop=self.client.loop)
                for future in finished:
                    result = future.result()
                    i = index[future.key]
                    futures[i] = None
                    future.release()
                    bar.update(1)
                    yield i, result
        finally:
            # Every task not yielded, finished or not: a finished one the caller never received would stay on
            # the scheduler (with its result) for as long as anything still refers to its future.
            pending = [f for f in futures if f is not None]
            if pending:
                self.client.cancel(pending, force=True)

    @contextlib.contextmanager
    def claim(self, name: str, timeout_s: float | None = None):
        """Hold the cluster-wide lock ``name`` (a ``distributed.Lock``) for the ``with`` block: two clients
        of one scheduler do not do the same work at once."""
        lock = _import_distributed().Lock(name, scheduler_rpc=self.client.scheduler, loop=self.client.loop)
        if not lock.acquire(timeout=timeout_s):
            raise TimeoutError(f"could not claim {name} within {timeout_s} s")
        try:
            yield
        finally:
            lock.release()

    def close(self) -> None:
        """Disconnect; a local cluster is shut down (its worker processes end)."""
        with contextlib.suppress(Exception):
            self.client.close(timeout=5)
        if self._local is not None:
            with contextlib.suppress(Exception):
                self._local.close(timeout=10)


def _import_distributed():
    """Dask distributed, imported on first use only (an optional extra)."""
    try:
        return importlib.import_module("distributed")
    except ImportError:
        raise UserError("--workers/--scheduler", "Dask distributed is not installed (an optional extra of "
                        "matedit)", "install it: pip install '.[distributed]' (or pip install "
                        "'dask[distributed]>=2024.1'), or run without --workers/--scheduler") from None


def _connect(settings: ClusterSettings) -> Cluster:
    distributed = _import_distributed()
    timeout = float(settings.connect_timeout_s)
    if settings.workers is not None:
        local = distributed.LocalCluster(n_workers=settings.workers, threads_per_worker=settings.threads_per_worker,
                                         processes=True, dashboard_address=None, silence_logs=logging.ERROR)
        return Cluster(distributed.Client(local, set_as_default=False), settings, local)
    where = f"--scheduler {settings.scheduler}"
    t0 = time.monotonic()
    try:
        client = distributed.Client(settings.scheduler, timeout=f"{timeout}s", set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise UserError(where, f"no Dask scheduler answered within {timeout:g} s ({type(exc).__name__}: "
                        f"{str(exc).splitlines()[0] if str(exc) else 'no answer'})",
                        f"start one there (dask scheduler; then dask worker ADDRESS --nthreads 1 on each host), "
                        f"check the address and port, or unset ${SCHEDULER_ENV}") from None
    try:
        client.wait_for_workers(1, timeout=max(1.0, timeout - (time.monotonic() - t0)))
    except (TimeoutError, OSError):
        client.close()
        raise UserError(where, f"the scheduler has no worker (none joined within {timeout:g} s)",
                        "start workers: dask worker ADDRESS --nthreads 1 on each host") from None
    return Cluster(client, settings)


def _check_versions(cluster: Cluster) -> None:
    mine = cluster.fingerprint
    theirs = cluster.client.run(_worker_fingerprint)
    bad = {addr: version_mismatch(fp, mine) for addr, fp in theirs.items()}
    bad = {a: p for a, p in bad.items() if p}
    if bad:
        addr, problem = next(iter(sorted(bad.items())))
        more = f" (and {len(bad) - 1} other worker(s))" if len(bad) > 1 else ""
        raise _mismatch_error(f"worker {addr}{more}", problem)


@contextlib.contextmanager
def open_cluster(settings: ClusterSettings | None, *, progress: bool = True):
    """``with open_cluster(cluster_settings(...)) as cluster:`` -- the connected, version-checked
    :class:`Cluster` (None: in-process, nothing imported), active for the block (:func:`active_cluster`).

    Raises
    ------
    UserError
        Dask missing, a scheduler that does not answer or has no worker, a worker with other code.
    """
    if settings is None:
        yield None
        return
    cluster = _connect(settings.validate())
    token = None
    try:
        _check_versions(cluster)
        if progress:
            print(f"matedit: running on {cluster.describe()}", file=sys.stderr, flush=True)
        token = _ACTIVE.set(cluster)
        yield cluster
    finally:
        if token is not None:
            _ACTIVE.reset(token)
        cluster.close()


def active_cluster() -> Cluster | None:
    """The cluster of the innermost :func:`open_cluster` block of this thread, or None (in-process; always
    None inside a task on a worker, so a task never submits tasks of its own)."""
    return _ACTIVE.get()
