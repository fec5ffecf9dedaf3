"""Joint sources: where a capture's robot joint angles come from.

- ``request``: the joints arrive in the capture request (no object here).
- ``tcp``: ``TcpJointSource`` listens on a TCP port (loopback unless configured) for the
  robot controller's joint readings as text lines, ``j1 j2 ... jN`` in degrees separated
  by spaces, commas or semicolons (``\\r\\n`` or ``\\n``). Each line is stamped with the
  host's monotonic clock when it arrives; a capture takes the reading nearest in time.
- ``sim``: any object with ``joints_at(monotonic_ns) -> JointReading | None`` plugged in by
  ``Daemon(joint_source=...)``; ``SimulatedJoints`` is the simplest such robot (it is where
  it was last told to be), used by tests and usable by ``lvdtctl demo``.
"""

from __future__ import annotations

import bisect
import logging
import math
import re
import socket
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Protocol

log = logging.getLogger(__name__)

_SPLIT = re.compile(r"[\s,;]+")


@dataclass(frozen=True, slots=True)
class JointReading:
    """Joint angles in degrees, stamped with ``time.monotonic_ns()`` at receipt."""

    joints_deg: tuple[float, ...]
    monotonic_ns: int


class JointSource(Protocol):
    def joints_at(self, monotonic_ns: int) -> JointReading | None: ...


def parse_joint_line(line: str, n_joints: int) -> tuple[float, ...]:
    """Parse ``"0.0 30.1 10.2 0 40 0"`` into degrees; raises ValueError naming the problem."""
    fields = [f for f in _SPLIT.split(line.strip()) if f]
    if len(fields) != n_joints:
        raise ValueError(f"expected {n_joints} joint values, got {len(fields)}")
    values = tuple(float(f) for f in fields)
    if not all(math.isfinite(v) for v in values):
        raise ValueError("joint values must be finite")
    return values


class _History:
    """Recent joint readings, oldest first, bounded in length."""

    def __init__(self, maxlen: int = 4096) -> None:
        self._readings: deque[JointReading] = deque(maxlen=maxlen)
        self._lock = threading.Lock()

    def add(self, reading: JointReading) -> None:
        with self._lock:
            self._readings.append(reading)

    def latest(self) -> JointReading | None:
        with self._lock:
            return self._readings[-1] if self._readings else None

    def nearest(self, monotonic_ns: int) -> JointReading | None:
        with self._lock:
            readings = list(self._readings)
        if not readings:
            return None
        times = [r.monotonic_ns for r in readings]
        i = bisect.bisect_left(times, monotonic_ns)
        candidates = readings[max(0, i - 1) : i + 1]
        return min(candidates, key=lambda r: abs(r.monotonic_ns - monotonic_ns))


class SimulatedJoints:
    """A simulated robot that is exactly where it was last moved (``move_to``)."""

    def __init__(self, joints_deg: tuple[float, ...] | list[float] | None = None) -> None:
        self._history = _History()
        if joints_deg is not None:
            self.move_to(joints_deg)

    def move_to(self, joints_deg) -> None:
        self._history.add(JointReading(tuple(float(q) for q in joints_deg), time.monotonic_ns()))

    def joints_at(self, monotonic_ns: int) -> JointReading | None:
        # The robot stays where it is: the latest reading holds until the next move.
        latest = self._history.latest()
        if latest is None:
            return None
        return JointReading(latest.joints_deg, max(monotonic_ns, latest.monotonic_ns))

    def latest(self) -> JointReading | None:
        return self._history.latest()


class TcpJointSource:
    """Listens on ``host:port`` for joint-reading text lines from the robot controller.

    ``.start()`` binds (port 0 picks a free port; see ``.address``), ``.stop()`` closes.
    Bad lines are counted in ``.bad_lines`` and ignored; several controllers may connect.
    Raises ``OSError`` from ``start()`` if the address cannot be bound.
    """

    MAX_LINE = 4096

    def __init__(self, host: str, port: int, *, n_joints: int) -> None:
        self.host, self.port, self.n_joints = host, port, n_joints
        self._history = _History()
        self.bad_lines = 0
        self.lines = 0
        # Why the last bad line was refused (a controller sending 5 joints to a 6-joint
        # daemon must be visible in status and in the capture's refusal, not only in debug).
        self.last_error: str | None = None
        self._last_kind: str | None = None
        self._server: socket.socket | None = None
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []

    @property
    def address(self) -> tuple[str, int]:
        assert self._server is not None
        return self._server.getsockname()[:2]

    def start(self) -> None:
        family = socket.AF_INET6 if ":" in self.host else socket.AF_INET
        server = socket.socket(family, socket.SOCK_STREAM)
        server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        server.bind((self.host, self.port))
        server.listen(4)
        server.settimeout(0.2)
        self._server = server
        t = threading.Thread(target=self._accept_loop, name="lvdtd-joints-tcp", daemon=True)
        t.start()
        self._threads.append(t)

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2)
        if self._server is not None:
            self._server.close()

    def joints_at(self, monotonic_ns: int) -> JointReading | None:
        return self._history.nearest(monotonic_ns)

    def latest(self) -> JointReading | None:
        return self._history.latest()

    def _accept_loop(self) -> None:
        assert self._server is not None
        while not self._stop.is_set():
            try:
                conn, peer = self._server.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            log.info("joint source: controller connected from %s", peer)
            t = threading.Thread(
                target=self._read_loop, args=(conn,), name="lvdtd-joints-conn", daemon=True
            )
            t.start()
            self._threads = [x for x in self._threads if x.is_alive()] + [t]

    def _read_loop(self, conn: socket.socket) -> None:
        conn.settimeout(0.2)
        buf = b""
        with conn:
            while not self._stop.is_set():
                try:
                    chunk = conn.recv(65536)
                except TimeoutError:
                    continue
                except OSError:
                    return
                if not chunk:
                    return
                stamp = time.monotonic_ns()
                buf += chunk
                *lines, buf = buf.split(b"\n")
                if len(buf) > self.MAX_LINE:
                    self._reject(f"line longer than {self.MAX_LINE} bytes")
                    buf = b""
                for raw in lines:
                    self._take(raw, stamp)

    def _take(self, raw: bytes, stamp: int) -> None:
        text = raw.decode("utf-8", errors="replace").strip()
        if not text or text.startswith("#"):
            return
        try:
            joints = parse_joint_line(text, self.n_joints)
        except ValueError as exc:
            self._reject(f"{exc} in {text[:60]!r}", kind=str(exc))
            return
        self.lines += 1
        self._history.add(JointReading(joints, stamp))

    def _reject(self, why: str, *, kind: str | None = None) -> None:
        self.bad_lines += 1
        # Warn once per kind of problem: a controller repeating it must not flood the journal.
        level = logging.DEBUG if self._last_kind == (kind or why) else logging.WARNING
        log.log(level, "joint source: ignored a line: %s", why)
        self._last_kind = kind or why
        self.last_error = why

    def counters(self) -> dict:
        """Lines taken and refused, and why the last refused one was (for ``status``)."""
        return {"lines": self.lines, "bad_lines": self.bad_lines,
                "last_error": self.last_error}
