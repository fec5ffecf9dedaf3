"""systemd notification from the running daemon: a datagram socket bound as NOTIFY_SOCKET
receives READY (once the IPC socket listens), STATUS with the device state, WATCHDOG while
acquisition progresses or deliberately retries, and STOPPING on shutdown."""

from __future__ import annotations

import socket
import time

from lvdt_daemon.client import Client
from lvdt_daemon.daemon import Daemon
from lvdt_daemon.sd_notify import SystemdNotifier
from tests.daemon.conftest import settings_for, wait_connected


def _messages(sock: socket.socket, until, timeout_s: float = 15.0) -> list[dict[str, str]]:
    """Datagrams as {KEY: value} until ``until(messages)`` holds."""
    got: list[dict[str, str]] = []
    deadline = time.monotonic() + timeout_s
    while not until(got):
        sock.settimeout(max(0.01, deadline - time.monotonic()))
        try:
            data = sock.recv(4096).decode()
        except TimeoutError:
            raise AssertionError(f"notifications so far: {got}") from None
        got.append(dict(line.split("=", 1) for line in data.split("\n")))
    return got


def test_ready_status_watchdog_and_stopping(short_dir, pty_adc):
    _, device = pty_adc
    notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    notify.bind(str(short_dir / "notify"))
    notifier = SystemdNotifier(env={"NOTIFY_SOCKET": str(short_dir / "notify"),
                                    "WATCHDOG_USEC": "200000"})
    settings = settings_for(short_dir, port=device.path)
    daemon = Daemon(settings, notifier=notifier)
    try:
        daemon.start()
        first = _messages(notify, lambda m: len(m) >= 1)[0]
        assert first["READY"] == "1"
        assert settings.daemon.socket.exists()  # READY came after the socket listens
        with Client(settings.daemon.socket) as client:
            wait_connected(client)
            seen = _messages(notify, lambda m: sum("WATCHDOG" in x for x in m) >= 3)
            assert any("connected" in x.get("STATUS", "") for x in seen)
            device.unplug()
            # Retrying a lost device is deliberate: the watchdog is still fed.
            seen = _messages(notify, lambda m: any("disconnected" in x.get("STATUS", "")
                                                   for x in m))
            seen = _messages(notify, lambda m: sum("WATCHDOG" in x for x in m) >= 3)
            assert all("READY" not in x and "STOPPING" not in x for x in seen)
            device.replug()
    finally:
        daemon.stop()
    rest = _messages(notify, lambda m: any("STOPPING" in x for x in m))
    assert rest[-1]["STOPPING"] == "1"
    notify.close()
