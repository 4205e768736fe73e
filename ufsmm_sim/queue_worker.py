"""A consumer thread behind a bounded queue, for outputs that must not stall the loop.

The video sink (compose, overlay, encode) and the H264 writer (frames into ffmpeg's pipe) each
hand their work to one: the loop puts an item and goes on; the thread handles items in order.
After the handler fails the thread keeps draining the queue without handling, so a producer
never blocks on a dead consumer, and keeps the first failure for the producer's thread to
raise (exceptions do not cross threads by themselves).
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable
from typing import Any

_STOP = object()


class QueueWorker:
    """A daemon thread applying ``handle`` to each item :meth:`put` to it, in order.

    Parameters
    ----------
    handle : callable
        ``handle(item)``, run on the worker thread.
    name : str
        The thread's name.
    maxsize : int
        Items waiting at most (then :meth:`put` waits).
    catch : tuple of exception types
        Failures of ``handle`` kept in :attr:`error` (others end the thread as usual).
    """

    def __init__(
        self,
        handle: Callable[[Any], None],
        *,
        name: str,
        maxsize: int,
        catch: tuple[type[BaseException], ...] = (BaseException,),
    ) -> None:
        self._handle = handle
        self._catch = catch
        self.error: BaseException | None = None
        self._queue: queue.Queue = queue.Queue(maxsize=maxsize)
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    @property
    def alive(self) -> bool:
        """Whether the thread still takes items (False after :meth:`close`)."""
        return self._thread.is_alive()

    def put(self, item: Any) -> None:
        """Queue ``item`` (waits while ``maxsize`` items wait)."""
        self._queue.put(item)

    def close(self) -> None:
        """Handle what is queued, then stop the thread. Safe to call twice."""
        if self._thread.is_alive():
            self._queue.put(_STOP)
            self._thread.join()

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if item is _STOP:
                return
            if self.error is not None:
                continue  # drain: the producer learns of the failure on its next put
            try:
                self._handle(item)
            except self._catch as exc:  # handed to the producer's thread
                self.error = exc
