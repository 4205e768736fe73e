"""Worker processes of a batched push env: each holds a contiguous share of the N twins as a
serial sub-batch and steps it on its own core (``MicroPushVectorEnv(parallel="processes")``).

Why processes as well as threads: a control step is mostly Python (the actuation's glue, the
hold bookkeeping, the observation: ``benchmarks/results/vector_env.md``), which holds the GIL,
so threads overlap only the compiled, GIL-free share of a step. Gymnasium's own
``AsyncVectorEnv`` runs one env per process and pays a message per env per step, about as
much as a ~0.7 ms step itself; here one message per *worker* per step carries a whole share of
envs (N / workers steps of work). A batch step still pays ~1 ms of pickling, waking the
workers and merging their answers, so the gain grows with N: x1.5 over a serial batch at
N = 64 on 2 cores, x1.1 at N = 8 (benchmarks/results/vector_env.md).

Each worker builds ``MicroPushVectorEnv(n_k, num_threads=1, ...)`` (a serial batch) of the
same env class and arguments, and the parent sends it the same per-env seeds and actions a
serial batch would give those envs, so the batch stays bit-identical to N single envs. The
parent merges the shares' batched observations and info dicts (:func:`merge_infos`, the
layout of Gymnasium's ``VectorEnv._add_info``).

Processes start with the ``spawn`` method: a fresh interpreter, no inherited threads or GL
state (forking a process that holds MuJoCo or OpenGL threads is unsafe); as with any spawned
pool, a script that builds such a batch at its top level needs the ``if __name__ ==
"__main__":`` guard (the workers import the main module). A worker's exception
is sent back and raised in the caller, with the worker's traceback attached as a note.
"""

from __future__ import annotations

import multiprocessing as mp
import traceback
from typing import Any

import numpy as np

#: seconds a worker may take to start (import MuJoCo, load the compiled kernels, build its
#: envs) or to close before it is terminated
START_TIMEOUT_S = 120.0
CLOSE_TIMEOUT_S = 10.0


def _serve(conn, n: int, env_class: type, sub_kwargs: dict[str, Any]) -> None:
    """A worker's loop: build the share's serial sub-batch, then answer requests."""
    from ufsmm_sim.envs.vector import MicroPushVectorEnv

    try:
        sub = MicroPushVectorEnv(n, env_class=env_class, **sub_kwargs)
    except BaseException as exc:  # noqa: BLE001 - every failure goes back to the parent
        conn.send(("error", exc, traceback.format_exc()))
        conn.close()
        return
    conn.send(
        (
            "ok",
            {
                "single_observation_space": sub.single_observation_space,
                "single_action_space": sub.single_action_space,
                "metadata": sub.metadata,
                "render_mode": sub.render_mode,
            },
            None,
        )
    )
    while True:
        try:
            cmd, args, kwargs = conn.recv()
        except EOFError:  # the parent went away
            break
        try:
            if cmd == "close":
                sub.close()
                conn.send(("ok", None, None))
                break
            if cmd == "get_attr":
                out = sub.get_attr(*args)
            else:
                out = getattr(sub, cmd)(*args, **kwargs)
            conn.send(("ok", out, None))
        except BaseException as exc:  # noqa: BLE001
            conn.send(("error", exc, traceback.format_exc()))
    conn.close()


class WorkerPool:
    """Parent-side handles of the worker processes, one share of envs each.

    Parameters
    ----------
    shares : list of int arrays
        The env indices of each worker (contiguous, in order).
    env_class : type
        The single env class (picklable: a module-level class).
    sub_kwargs : dict
        Keyword arguments of each worker's ``MicroPushVectorEnv`` (picklable).
    """

    #: the commands a worker answers (``MicroPushVectorEnv`` methods of the sub-batch)
    COMMANDS = ("reset", "step", "call", "get_attr", "set_attr", "close")

    def __init__(self, shares: list[np.ndarray], env_class: type, sub_kwargs: dict) -> None:
        ctx = mp.get_context("spawn")
        self.shares = shares
        self._conns = []
        self._procs = []
        self.alive = True
        try:
            for k, idx in enumerate(shares):
                parent, child = ctx.Pipe()
                p = ctx.Process(
                    target=_serve,
                    args=(child, len(idx), env_class, sub_kwargs),
                    name=f"ufsmm-vec-{k}",
                    daemon=True,
                )
                p.start()
                child.close()
                self._conns.append(parent)
                self._procs.append(p)
            self.info = self._gather(timeout=START_TIMEOUT_S)[0]
        except BaseException:
            self.terminate()
            raise

    def request(self, cmd: str, per_worker: list[tuple[tuple, dict] | None]) -> list[Any]:
        """Send ``cmd(*args, **kwargs)`` to each worker whose entry is not None, then wait for
        every answer (None for the skipped); re-raise the first worker's exception after all
        have answered, so no worker is left mid-request."""
        if cmd not in self.COMMANDS:
            raise ValueError(f"unknown worker command {cmd!r}; allowed: {self.COMMANDS}")
        if not self.alive:
            raise RuntimeError("the worker processes are closed")
        for conn, req in zip(self._conns, per_worker, strict=True):
            if req is not None:
                conn.send((cmd, *req))
        return self._gather(skip=[req is None for req in per_worker])

    def _gather(self, skip: list[bool] | None = None, timeout: float | None = None) -> list:
        out, failure = [], None
        for k, conn in enumerate(self._conns):
            if skip is not None and skip[k]:
                out.append(None)
                continue
            if timeout is not None and not conn.poll(timeout):
                raise TimeoutError(f"worker {k} did not answer within {timeout:.0f} s")
            try:
                tag, value, tb = conn.recv()
            except EOFError:
                raise RuntimeError(
                    f"worker process {k} died (exit code {self._procs[k].exitcode})"
                ) from None
            if tag == "error" and failure is None:
                value.add_note(f"raised in worker process {k}:\n{tb}")
                failure = value
            out.append(value if tag == "ok" else None)
        if failure is not None:
            raise failure
        return out

    def close(self) -> None:
        """Close every worker's envs (coils at zero) and join the processes."""
        if not self.alive:
            return
        try:
            self.request("close", [((), {})] * len(self._conns))
        finally:
            self.terminate()

    def terminate(self) -> None:
        self.alive = False
        for p in self._procs:
            p.join(CLOSE_TIMEOUT_S)
            if p.is_alive():
                p.terminate()
                p.join(CLOSE_TIMEOUT_S)
        for conn in self._conns:
            conn.close()


def _empty_like(ref: np.ndarray, n: int) -> np.ndarray:
    """What ``VectorEnv._add_info`` holds for ``n`` envs that did not set a key."""
    if ref.dtype == object:
        return np.full((n, *ref.shape[1:]), None, dtype=object)
    return np.zeros((n, *ref.shape[1:]), dtype=ref.dtype)


def merge_infos(parts: list[dict], sizes: list[int]) -> dict:
    """One batched info dict from the shares' batched info dicts, in env order.

    Parameters
    ----------
    parts : list of dict
        Each share's info dict in Gymnasium's vector layout (``key`` an array over the
        share's envs and ``_key`` its bool mask; nested dicts alike); ``{}`` for a share
        that reported nothing.
    sizes : list of int
        Each share's number of envs.

    Returns
    -------
    dict
        The layout ``VectorEnv._add_info`` gives over all the envs: a key some shares lack is
        zero (None for object arrays) with a False mask there; each key keeps the dtype of the
        first share that has it, as ``_add_info`` keeps the first env's.
    """
    keys: list[str] = []
    for p in parts:
        keys.extend(k for k in p if k not in keys)
    out: dict[str, Any] = {}
    for k in keys:
        vals = [p.get(k) for p in parts]
        if any(isinstance(v, dict) for v in vals):
            out[k] = merge_infos([v if isinstance(v, dict) else {} for v in vals], sizes)
            continue
        ref = np.asarray(next(v for v in vals if v is not None))
        filled = [
            _empty_like(ref, n) if v is None else np.asarray(v).astype(ref.dtype, copy=False)
            for v, n in zip(vals, sizes, strict=True)
        ]
        out[k] = np.concatenate(filled)
    return out
