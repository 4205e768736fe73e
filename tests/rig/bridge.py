"""A TCP bridge to a pty, for testing the driver's ``socket://`` path against the real
firmware: what a serial-to-network adapter (ser2net, an ESP-Link) does for a real board.

:class:`PtyBridge` listens on 127.0.0.1 (an ephemeral port, loopback only), relays one
client at a time to the pty and back, optionally delays every byte by a fixed latency in
each direction (a slow USB-serial adapter or network), and can drop the connection
(a pulled cable) while the board keeps running.
"""

from __future__ import annotations

import contextlib
import os
import select
import socket
import threading
import time
import tty
from collections import deque


class PtyBridge:
    """Relay ``socket://127.0.0.1:PORT`` <-> ``pty_path``.

    Parameters
    ----------
    pty_path : str
        The emulator's pty.
    delay_s : float
        Latency added to every byte, each direction, s.
    """

    def __init__(self, pty_path: str, delay_s: float = 0.0) -> None:
        self.delay_s = delay_s
        self._srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._srv.bind(("127.0.0.1", 0))
        self._srv.listen(2)
        self.url = f"socket://127.0.0.1:{self._srv.getsockname()[1]}"
        self._pty = os.open(pty_path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        tty.setraw(self._pty)
        self._client: socket.socket | None = None
        self.connections = 0
        self._to_pty: deque[tuple[float, bytes]] = deque()
        self._to_client: deque[tuple[float, bytes]] = deque()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="pty-bridge", daemon=True)
        self._thread.start()

    def drop(self) -> None:
        """Close the client's connection (the host sees its port fail); bytes in flight are
        lost, the board is not touched."""
        with self._lock:
            if self._client is not None:
                with contextlib.suppress(OSError):
                    self._client.shutdown(socket.SHUT_RDWR)
                self._client.close()
                self._client = None
            self._to_client.clear()
            self._to_pty.clear()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.drop()
        self._srv.close()
        os.close(self._pty)

    def __enter__(self) -> PtyBridge:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _run(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                client = self._client
            rlist = [self._srv, self._pty] + ([client] if client is not None else [])
            ready, _, _ = select.select(rlist, [], [], 0.002)
            now = time.monotonic()
            if self._srv in ready:
                new, _ = self._srv.accept()
                new.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                self.drop()  # one client at a time, as a serial port has
                with self._lock:
                    self._client = new
                    self.connections += 1
                continue
            if self._pty in ready:
                try:
                    data = os.read(self._pty, 4096)
                except BlockingIOError:
                    data = b""
                if data and client is not None:
                    with self._lock:
                        self._to_client.append((now + self.delay_s, data))
            if client is not None and client in ready:
                try:
                    data = client.recv(4096)
                except OSError:
                    data = b""
                if data:
                    with self._lock:
                        self._to_pty.append((now + self.delay_s, data))
                else:  # the host closed its end
                    with self._lock:
                        if self._client is client:
                            self._client = None
                    client.close()
            self._deliver(now)

    def _deliver(self, now: float) -> None:
        with self._lock:
            while self._to_pty and self._to_pty[0][0] <= now:
                os.write(self._pty, self._to_pty.popleft()[1])
            while self._to_client and self._to_client[0][0] <= now:
                data = self._to_client.popleft()[1]
                if self._client is not None:
                    try:
                        self._client.sendall(data)
                    except OSError:
                        self._client = None
