"""ufsmm_sim.queue_worker: items handled in order on the worker thread; after a failure the
queue is drained unhandled (a producer never blocks) and the first failure is kept."""

from __future__ import annotations

import threading

from ufsmm_sim.queue_worker import QueueWorker


def test_items_are_handled_in_order_on_the_worker_thread():
    seen, threads = [], set()

    def handle(item):
        seen.append(item)
        threads.add(threading.current_thread().name)

    w = QueueWorker(handle, name="qw-test", maxsize=2)
    for i in range(50):
        w.put(i)
    w.close()
    assert seen == list(range(50)) and threads == {"qw-test"}
    assert not w.alive and w.error is None
    w.close()  # twice is fine


def test_a_failure_is_kept_and_the_rest_drained_without_blocking():
    seen = []

    def handle(item):
        if item == 3:
            raise BrokenPipeError("encoder gone")
        seen.append(item)

    w = QueueWorker(handle, name="qw-fail", maxsize=1, catch=(OSError,))
    for i in range(40):  # maxsize 1: this would hang if the worker stopped taking items
        w.put(i)
    w.close()
    assert seen == [0, 1, 2]
    assert isinstance(w.error, BrokenPipeError) and "encoder gone" in str(w.error)


def test_failures_outside_catch_are_not_swallowed(monkeypatch):
    caught = []
    monkeypatch.setattr(threading, "excepthook", lambda args: caught.append(args.exc_type))
    w = QueueWorker(lambda item: 1 / 0, name="qw-other", maxsize=1, catch=(OSError,))
    w.put(1)
    w._thread.join(5)
    assert caught == [ZeroDivisionError] and w.error is None and not w.alive
