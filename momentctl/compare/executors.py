"""Where the independent jobs of a comparison run: in this process, in local processes, on Ray.

A comparison is a set of independent jobs, one per (controller, seed): prepare the controller
(the OCP solve or the PPO training, the heavy part) and evaluate what it produced under every
scenario. An executor runs such jobs and hands back each result as it finishes; the caller
(:func:`momentctl.compare.compare`) puts them back in a fixed order, so the table is the same
whatever ran the jobs and in whatever order they finished (except ``compute_time``, a wall clock).

* :class:`SerialExecutor` (``"serial"``) -- one after the other in this process; exceptions
  propagate as raised. The default of :func:`~momentctl.compare.compare`.
* :class:`ProcessExecutor` (``"processes"``) -- a local pool of ``spawn``-ed worker processes,
  each single-threaded, each building its own CasADi solver and torch state. A job's inputs
  (task, controllers, evaluation settings) are sent with cloudpickle (so lambdas work); only
  plain results come back (rows, ControlSignals, NumPy arrays, strings), never a solver or a
  policy. The default of the CLI and of ``comparisons/run.py``.
* :class:`RayExecutor` (``"ray"``, optional extra ``momentctl[distributed]``) -- the same jobs
  as Ray tasks of 1 CPU each: ``ray.init(address=...)`` when an address is given (an existing
  cluster, e.g. ``"auto"`` or ``"ray://HOST:10001"``; every node needs momentctl installed),
  else a local cluster of ``jobs`` CPUs (default: all cores).

Every executor is a context manager; one executor may serve several comparisons (its pool or
Ray connection is kept until :meth:`Executor.close`).
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Iterator, Sequence
from typing import Any

__all__ = ["Executor", "SerialExecutor", "ProcessExecutor", "RayExecutor", "JobError", "make_executor", "EXECUTORS"]

EXECUTORS = ("serial", "processes", "ray")
_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


class JobError(RuntimeError):
    """A job failed in a worker (or its worker died); the message names the job and why."""


class Executor:
    """Runs ``fn(ctx, job)`` for every job; yields ``(index, result)`` as each finishes.

    ``ctx`` is shared by all jobs of one call (sent to each worker once where the backend
    allows); ``job`` is small. ``labels[i]`` names job ``i`` in error messages.
    """

    name = "executor"

    def run(
        self, fn: Callable[[Any, Any], Any], ctx: Any, jobs: Sequence[Any], labels: Sequence[str]
    ) -> Iterator[tuple[int, Any]]:
        raise NotImplementedError

    def close(self) -> None:
        """Release the pool / Ray connection (a no-op for the serial executor)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


class SerialExecutor(Executor):
    """Jobs one after the other in this process (exceptions propagate unchanged)."""

    name = "serial"

    def run(self, fn, ctx, jobs, labels):
        for i, job in enumerate(jobs):
            yield i, fn(ctx, job)


def _describe(exc: BaseException) -> str:
    status = getattr(exc, "status", None)
    return f"{type(exc).__name__}: {exc}" + (f" (solver status {status!r})" if status is not None else "")


def _single_thread() -> None:
    for v in _THREAD_VARS:
        os.environ[v] = "1"
    if "torch" in sys.modules:  # imported already: the variables above came too late for it
        sys.modules["torch"].set_num_threads(1)


_WORKER_CTX: dict = {}


def _process_call(key: str, blob: bytes, job):
    # The context is unpickled once per worker and comparison (so an OCP solved for ocp-inf
    # in this worker is reused by ppo-warm here, as in the serial executor).
    import cloudpickle

    _single_thread()
    if key not in _WORKER_CTX:
        _WORKER_CTX.clear()
        _WORKER_CTX[key] = cloudpickle.loads(blob)
    fn, ctx = _WORKER_CTX[key]
    return fn(ctx, job)


class ProcessExecutor(Executor):
    """A local pool of ``jobs`` spawned, single-threaded worker processes.

    Parameters
    ----------
    jobs : int, optional
        Worker processes (default: the machine's cores).
    """

    name = "processes"

    def __init__(self, jobs: int | None = None):
        if jobs is not None and (not isinstance(jobs, int) or isinstance(jobs, bool) or jobs < 1):
            raise ValueError(f"jobs must be a positive integer, got {jobs!r}")
        self.jobs = jobs or os.cpu_count() or 1
        self._pool = None

    def _get_pool(self):
        if self._pool is None:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor

            self._pool = ProcessPoolExecutor(
                max_workers=self.jobs, mp_context=mp.get_context("spawn"), initializer=_single_thread
            )
        return self._pool

    def run(self, fn, ctx, jobs, labels):
        import hashlib
        from concurrent.futures import FIRST_COMPLETED, wait
        from concurrent.futures.process import BrokenProcessPool

        import cloudpickle

        blob = cloudpickle.dumps((fn, ctx))
        key = hashlib.sha256(blob).hexdigest()
        pool = self._get_pool()
        futs = {pool.submit(_process_call, key, blob, job): i for i, job in enumerate(jobs)}
        pending = set(futs)
        try:
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for f in sorted(done, key=futs.get):
                    i = futs[f]
                    try:
                        res = f.result()
                    except BrokenProcessPool as exc:
                        self._pool = None
                        raise JobError(f"job {labels[i]}: its worker process died ({exc})") from exc
                    except Exception as exc:
                        raise JobError(f"job {labels[i]} failed: {_describe(exc)}") from exc
                    yield i, res
        except BaseException:
            # A failed job, Ctrl-C or a consumer that stopped: do not wait for the trainings in flight.
            self._abort()
            raise
        finally:
            for f in pending:
                f.cancel()

    def _abort(self) -> None:
        pool, self._pool = self._pool, None
        if pool is not None:
            procs = list((getattr(pool, "_processes", None) or {}).values())
            pool.shutdown(wait=False, cancel_futures=True)
            for proc in procs:
                if proc.is_alive():
                    proc.terminate()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def __repr__(self) -> str:
        return f"ProcessExecutor(jobs={self.jobs})"


def _ray_call(fn, ctx, job):
    _single_thread()
    return fn(ctx, job)


class RayExecutor(Executor):
    """Jobs as Ray tasks, ``cpus_per_job`` CPUs each (a training or a solve is single-threaded).

    Parameters
    ----------
    address : str, optional
        An existing cluster: ``"auto"`` (the one started on this node with ``ray start``) or
        ``"ray://HOST:10001"`` (Ray Client; needs ``ray[client]``). Its nodes need momentctl
        (and the extras the controllers use) installed. None: a local cluster of ``jobs`` CPUs.
    jobs : int, optional
        CPUs of the local cluster (default: the machine's cores); ignored with ``address``.
    cpus_per_job : float, default 1
        Resources declared per job.

    Notes
    -----
    If Ray is already initialized in this process, that session is used (and left running).
    """

    name = "ray"

    def __init__(self, address: str | None = None, jobs: int | None = None, cpus_per_job: float = 1.0):
        if jobs is not None and (not isinstance(jobs, int) or isinstance(jobs, bool) or jobs < 1):
            raise ValueError(f"jobs must be a positive integer, got {jobs!r}")
        if not cpus_per_job > 0:
            raise ValueError(f"cpus_per_job must be > 0, got {cpus_per_job!r}")
        self.address, self.jobs, self.cpus_per_job = address, jobs, float(cpus_per_job)
        self._started = False
        self._remote = None

    def _ray(self):
        try:
            import ray
        except ImportError:
            raise ImportError(
                "executor='ray' needs Ray: pip install 'momentctl[distributed]' (or pip install ray)"
            ) from None
        if not ray.is_initialized():
            env = {"env_vars": {v: "1" for v in _THREAD_VARS}}
            if self.address is not None:
                ray.init(address=self.address, runtime_env=env, log_to_driver=False)
            else:
                # Local workers import what this process imports (a script's or a test's own
                # controller classes are pickled by reference), like spawned processes do.
                env["env_vars"]["PYTHONPATH"] = os.pathsep.join(
                    dict.fromkeys(os.path.abspath(p or os.curdir) for p in sys.path)
                )
                ray.init(
                    num_cpus=self.jobs or os.cpu_count() or 1,
                    include_dashboard=False,
                    runtime_env=env,
                    log_to_driver=False,
                    configure_logging=False,
                )
            self._started = True
        if self._remote is None:
            self._remote = ray.remote(num_cpus=self.cpus_per_job, max_retries=0)(_ray_call)
        return ray

    def run(self, fn, ctx, jobs, labels):
        ray = self._ray()
        fn_ref, ctx_ref = ray.put(fn), ray.put(ctx)
        refs = {self._remote.remote(fn_ref, ctx_ref, job): i for i, job in enumerate(jobs)}
        pending = list(refs)
        try:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                for r in done:
                    i = refs[r]
                    try:
                        res = ray.get(r)
                    except Exception as exc:
                        cause = getattr(exc, "cause", None) or exc
                        raise JobError(f"job {labels[i]} failed on Ray: {_describe(cause)}") from exc
                    yield i, res
        finally:
            for r in pending:
                ray.cancel(r, force=True)

    def close(self) -> None:
        if self._started:
            import ray

            ray.shutdown()
            self._started = False
            self._remote = None

    def __repr__(self) -> str:
        return f"RayExecutor(address={self.address!r}, jobs={self.jobs})"


def make_executor(
    executor: str | Executor | None = None, *, jobs: int | None = None, address: str | None = None
) -> Executor:
    """An executor from its name (``"serial"``, ``"processes"``, ``"ray"``); an Executor is returned as is.

    ``jobs``: worker processes / local Ray CPUs; ``address``: a Ray cluster (``"ray"`` only).
    """
    if isinstance(executor, Executor):
        return executor
    name = "serial" if executor is None else executor
    if address is not None and name != "ray":
        raise ValueError(f"address is a Ray cluster address; it needs executor='ray', got executor={name!r}")
    if name == "serial":
        return SerialExecutor()
    if name == "processes":
        return ProcessExecutor(jobs)
    if name == "ray":
        return RayExecutor(address, jobs)
    raise ValueError(f"executor must be one of {EXECUTORS} or an Executor, got {executor!r}")
