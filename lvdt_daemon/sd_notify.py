"""systemd service notification (``sd_notify(3)``) without libsystemd.

Under ``Type=notify`` systemd passes the daemon the address of a datagram socket in
``NOTIFY_SOCKET``; the daemon sends it newline-separated ``KEY=value`` assignments:
``READY=1`` once it serves clients, ``STATUS=...`` for ``systemctl status``, ``WATCHDOG=1``
to keep the watchdog from killing it, ``STOPPING=1`` when it begins to shut down.

Outside systemd (a terminal, a test) ``NOTIFY_SOCKET`` is unset and every call is a no-op, so
the daemon calls the notifier unconditionally. A failed send is logged, never raised: losing a
status update must not take the acquisition down (systemd's own ``sd_notify`` behaves the same
way, returning an error the caller is free to ignore).
"""

from __future__ import annotations

import logging
import os
import socket
import threading
from collections.abc import Mapping

log = logging.getLogger(__name__)

__all__ = ["SystemdNotifier", "notify_address"]


def notify_address(value: str | None) -> str | None:
    """The ``AF_UNIX`` address for a ``NOTIFY_SOCKET`` value, or None if it is not usable.

    An absolute path is used as is; a leading ``@`` names a Linux abstract socket (the ``@``
    becomes a NUL byte). Anything else (unset, empty, relative, systemd's ``vsock:`` form) is
    not supported here and disables notification.
    """
    if not value:
        return None
    if value.startswith("/"):
        return value
    if value.startswith("@") and len(value) > 1:
        return "\0" + value[1:]
    return None


def _watchdog_interval_s(env: Mapping[str, str], pid: int) -> float | None:
    """Half the ``WATCHDOG_USEC`` period in seconds, as ``sd_watchdog_enabled(3)`` advises.

    None when the watchdog is off, the value is not a positive integer, or ``WATCHDOG_PID``
    names another process (the watchdog was meant for a parent, not for us).
    """
    usec_text = env.get("WATCHDOG_USEC")
    if not usec_text:
        return None
    pid_text = env.get("WATCHDOG_PID")
    if pid_text:
        try:
            if int(pid_text) != pid:
                return None
        except ValueError:
            log.warning("ignoring WATCHDOG_PID=%r: not a process id", pid_text)
            return None
    try:
        usec = int(usec_text)
    except ValueError:
        log.warning("ignoring WATCHDOG_USEC=%r: not an integer", usec_text)
        return None
    if usec <= 0:
        return None
    return usec / 2e6


class SystemdNotifier:
    """Sends state changes to systemd's notification socket; a no-op outside systemd.

    ``env`` defaults to ``os.environ`` (read once, at construction); ``pid`` defaults to this
    process and only matters for ``WATCHDOG_PID``. Every send method returns True if the
    datagram went out and False if notification is off or the send failed; none raises.
    Safe to call from several threads.
    """

    def __init__(self, env: Mapping[str, str] | None = None, *, pid: int | None = None) -> None:
        env = os.environ if env is None else env
        raw = env.get("NOTIFY_SOCKET")
        self._address = notify_address(raw)
        if raw and self._address is None:
            log.warning("NOTIFY_SOCKET=%r is not a path or @abstract name; not notifying", raw)
        self.watchdog_interval_s: float | None = _watchdog_interval_s(
            env, os.getpid() if pid is None else pid
        )
        self._sock: socket.socket | None = None
        self._lock = threading.Lock()
        self._failed_before = False

    @property
    def enabled(self) -> bool:
        """True when running under a service manager that asked for notifications."""
        return self._address is not None

    def ready(self, status: str | None = None) -> bool:
        """``READY=1``: startup finished (the socket listens), optionally with a status line."""
        fields = {"READY": "1"}
        if status is not None:
            fields["STATUS"] = status
        return self.notify(fields)

    def status(self, text: str) -> bool:
        """``STATUS=text``: one line shown by ``systemctl status`` (newlines become spaces)."""
        return self.notify({"STATUS": text})

    def watchdog(self) -> bool:
        """``WATCHDOG=1``: the service is alive; send at least every ``watchdog_interval_s``."""
        return self.notify({"WATCHDOG": "1"})

    def stopping(self, status: str | None = None) -> bool:
        """``STOPPING=1``: shutdown has begun, so systemd does not mistake it for a hang."""
        fields = {"STOPPING": "1"}
        if status is not None:
            fields["STATUS"] = status
        return self.notify(fields)

    def notify(self, fields: Mapping[str, str]) -> bool:
        """Send ``fields`` as one datagram of ``KEY=value`` lines (the sd_notify wire format).

        A value's newlines would start a new assignment, so they are replaced by spaces.
        """
        if self._address is None or not fields:
            return False
        payload = "\n".join(
            f"{key}={str(value).replace(chr(10), ' ')}" for key, value in fields.items()
        ).encode("utf-8", errors="replace")
        with self._lock:
            try:
                if self._sock is None:
                    self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
                    self._sock.setblocking(False)  # never stall acquisition on a full queue
                    # Children (none today) must not inherit our notification socket.
                    self._sock.set_inheritable(False)
                self._sock.sendto(payload, self._address)
            except OSError as exc:
                self._report_failure(exc)
                return False
        return True

    def close(self) -> None:
        """Close the notification socket; a later send reopens it."""
        with self._lock:
            if self._sock is not None:
                self._sock.close()
                self._sock = None

    def __enter__(self) -> SystemdNotifier:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def _report_failure(self, exc: OSError) -> None:
        # Warn once so a misconfiguration is visible, then stay quiet: the watchdog may send
        # several times a second and the journal must not fill with the same line.
        if self._failed_before:
            log.debug("sd_notify send failed: %s", exc)
        else:
            log.warning("sd_notify send to NOTIFY_SOCKET failed: %s", exc)
            self._failed_before = True
