"""Run independent tasks on all local cores or on a Ray cluster, results in input order.

One small layer shared by everything that farms out replays (``fit``, campaigns): a task is
a picklable top-level function applied to a picklable item (a config, a seed, a session
segment) returning a plain record. There is no scheduler here: a local
:class:`concurrent.futures.ProcessPoolExecutor` or Ray's own does the scheduling.

* ``workers=1``: inline, in this process (no pickling; tracebacks as usual).
* ``workers=None`` or ``N > 1``: a local process pool of ``N`` (default: every core this
  process may use). Workers start with ``forkserver`` (``spawn`` where that is missing), never
  ``fork``: a fork copies the parent's threads' locks and its OpenGL context.
* ``ray_address``: Ray. ``"auto"`` or ``"HOST:PORT"`` joins a running cluster
  (``ray start --head`` on one machine, ``ray start --address`` on the others);
  ``"local"`` starts a private local Ray instance for this pool. If Ray is already
  initialised in this process (``ray.init(...)`` by the caller) that connection is used and
  left open.

Tasks must not rely on process-global state (MuJoCo callbacks are process-global): pass
everything a task needs in its item, including seeds.

Examples
--------
>>> from ufsmm_sim.parallel import map_tasks
>>> map_tasks(pow, [2, 3], workers=1)        # doctest: +SKIP
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Iterable, Sequence
from typing import Any

from ufsmm_sim.errors import ConfigError

Progress = Callable[[int, int], None]
"""``progress(done, total)``, called in the caller's process as tasks finish."""


def available_cores() -> int:
    """Cores this process may run on (its CPU affinity), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def _check_workers(workers: int | None) -> int:
    if workers is None:
        return available_cores()
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ConfigError(
            f"workers must be a positive integer or None (all cores), got {workers!r}"
        )
    return workers


def _ray():
    try:
        import ray
    except ModuleNotFoundError as exc:
        raise ConfigError(
            "Ray is not installed: pip install 'ufsmm-sim[ray]' (or pip install 'ray>=2.9') to "
            "run tasks on a Ray cluster"
        ) from exc
    return ray


class TaskPool:
    """A reusable pool (local processes or Ray) for many :meth:`map` calls.

    Parameters
    ----------
    workers : int, optional
        Local processes (default: all cores; 1: inline). With Ray and ``ray_address="local"``
        the CPUs given to the private Ray instance.
    ray_address : str, optional
        ``"auto"``, ``"HOST:PORT"`` or ``"local"`` (see the module docstring).

    Use as a context manager; :meth:`close` shuts down what the pool started (never a Ray
    connection the caller opened).
    """

    def __init__(self, workers: int | None = None, ray_address: str | None = None) -> None:
        self.workers = _check_workers(workers)
        self.ray_address = ray_address
        self._executor = None
        self._ray = None
        self._ray_started = False
        self._remote = {}
        if ray_address is not None:
            if not isinstance(ray_address, str) or not ray_address.strip():
                raise ConfigError(
                    f"ray_address must be 'auto', 'local' or HOST:PORT, got {ray_address!r}"
                )
            ray = _ray()
            if not ray.is_initialized():
                kw: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
                if ray_address == "local":
                    kw["num_cpus"] = self.workers if workers is not None else None
                else:
                    kw["address"] = ray_address
                try:
                    ray.init(**kw)
                except (ConnectionError, RuntimeError, ValueError) as exc:
                    raise ConfigError(
                        f"cannot connect to Ray at {ray_address!r} ({exc}); start a cluster with "
                        "'ray start --head' or use ray_address='local'"
                    ) from exc
                self._ray_started = True
            self._ray = ray

    @property
    def kind(self) -> str:
        """``"inline"``, ``"processes"`` or ``"ray"``."""
        if self._ray is not None:
            return "ray"
        return "inline" if self.workers == 1 else "processes"

    @property
    def parallelism(self) -> int:
        """How many tasks can run at once (Ray: the cluster's CPUs)."""
        if self._ray is not None:
            return max(1, int(self._ray.cluster_resources().get("CPU", 1)))
        return self.workers

    def map(
        self, fn: Callable[[Any], Any], items: Iterable[Any], progress: Progress | None = None
    ) -> list:
        """``[fn(item) for item in items]``, run in parallel; results in input order.

        The first task that raises makes ``map`` raise that exception (the others are
        cancelled or left to finish).
        """
        items = list(items)
        n = len(items)
        if n == 0:
            return []
        if self._ray is not None:
            return self._map_ray(fn, items, progress)
        if self.workers == 1 or n == 1:
            out = []
            for i, it in enumerate(items):
                out.append(fn(it))
                if progress is not None:
                    progress(i + 1, n)
            return out
        ex = self._local_executor()
        futures = [ex.submit(fn, it) for it in items]
        if progress is not None:
            from concurrent.futures import as_completed

            for done, _f in enumerate(as_completed(futures), start=1):
                progress(done, n)
        try:
            return [f.result() for f in futures]
        except BaseException:
            for f in futures:
                f.cancel()
            raise

    def _local_executor(self):
        if self._executor is None:
            from concurrent.futures import ProcessPoolExecutor

            methods = multiprocessing.get_all_start_methods()
            ctx = multiprocessing.get_context("forkserver" if "forkserver" in methods else "spawn")
            self._executor = ProcessPoolExecutor(max_workers=self.workers, mp_context=ctx)
        return self._executor

    def _map_ray(self, fn, items: Sequence, progress: Progress | None) -> list:
        ray = self._ray
        remote = self._remote.get(fn)
        if remote is None:
            remote = self._remote[fn] = ray.remote(fn)
        refs = [remote.remote(it) for it in items]
        if progress is not None:
            pending, done = list(refs), 0
            while pending:
                ready, pending = ray.wait(pending, num_returns=1)
                done += len(ready)
                progress(done, len(refs))
        return ray.get(refs)

    def close(self) -> None:
        """Shut down the local processes / the Ray instance this pool started."""
        if self._executor is not None:
            self._executor.shutdown(cancel_futures=True)
            self._executor = None
        if self._ray is not None and self._ray_started:
            self._ray.shutdown()
        self._ray = None
        self._remote = {}

    def __enter__(self) -> TaskPool:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def map_tasks(
    fn: Callable[[Any], Any],
    items: Iterable[Any],
    *,
    workers: int | None = None,
    ray_address: str | None = None,
    progress: Progress | None = None,
) -> list:
    """Run ``fn`` over ``items`` in parallel and return the results in input order.

    Parameters
    ----------
    fn : callable
        A picklable top-level function of one item.
    items : iterable
        Picklable items (configs, seeds, segments).
    workers : int, optional
        Local processes: default all cores, 1 runs inline.
    ray_address : str, optional
        Run on Ray instead: ``"auto"``, ``"HOST:PORT"`` or ``"local"``.
    progress : callable, optional
        ``progress(done, total)`` as tasks finish.

    Raises
    ------
    ConfigError
        Bad ``workers``, Ray missing or unreachable.
    """
    with TaskPool(workers=workers, ray_address=ray_address) as pool:
        return pool.map(fn, items, progress=progress)
