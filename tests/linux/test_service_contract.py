"""The daemon keeps the contract lvdtd.service relies on, run the way systemd runs it.

systemd starts ``lvdtctl daemon --config FILE`` with ``NOTIFY_SOCKET``, ``WATCHDOG_USEC`` and
``WATCHDOG_PID`` (the main pid) set; ``Type=notify`` waits for READY=1, ``WatchdogSec=`` kills
a daemon that stops sending WATCHDOG=1, and stop sends SIGTERM, after which a non-zero exit
would count as a failure (``Restart=on-failure``). Here a bound datagram socket plays systemd.
The ADC is absent throughout: the daemon must still become ready and keep the watchdog fed
while it deliberately retries.
"""

import os
import signal
import socket
import stat
import subprocess
import sys
from pathlib import Path

import pytest

WATCHDOG_USEC = 1_000_000  # the daemon must then pet at least every 0.5 s
RECEIVE_TIMEOUT_S = 20.0  # generous for a cold import on a slow CI machine; never a speed test


def lvdtctl() -> Path:
    path = Path(sys.executable).with_name("lvdtctl")
    if not path.exists():
        pytest.skip(f"{path} is not installed (pip install -e .)")
    return path


@pytest.fixture
def systemd_socket(tmp_path):
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(tmp_path / "notify"))
    sock.settimeout(RECEIVE_TIMEOUT_S)
    yield sock
    sock.close()


def receive(sock: socket.socket) -> dict[str, str]:
    """One sd_notify datagram as {KEY: value}."""
    try:
        data = sock.recv(4096).decode()
    except TimeoutError:
        pytest.fail(f"no notification within {RECEIVE_TIMEOUT_S} s")
    return dict(line.split("=", 1) for line in data.split("\n"))


def test_ready_status_watchdog_and_clean_stop_like_under_systemd(tmp_path, systemd_socket):
    ipc_socket = tmp_path / "lvdtd.sock"
    config = tmp_path / "lvdtd.toml"
    config.write_text(
        f'[device]\nport = "{tmp_path / "no-adc-here"}"\n'
        f'[daemon]\nsocket = "{ipc_socket}"\nlog_dir = "{tmp_path / "logs"}"\n'
    )
    env = {
        key: value
        for key, value in os.environ.items()
        if not key.startswith(("LVDT_", "NOTIFY_", "WATCHDOG_"))
    }
    env.update(NOTIFY_SOCKET=str(tmp_path / "notify"), WATCHDOG_USEC=str(WATCHDOG_USEC))
    # systemd sets WATCHDOG_PID to the main pid: the shell learns it, then becomes the daemon.
    command = ["sh", "-c", 'WATCHDOG_PID=$$ exec "$@"', "sh"]
    command += [str(lvdtctl()), "daemon", "--config", str(config)]
    daemon = subprocess.Popen(
        command, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        first = receive(systemd_socket)
        assert first.get("READY") == "1", first
        # READY means clients can connect now, device or not.
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as client:
            client.connect(str(ipc_socket))
        assert stat.S_IMODE(ipc_socket.stat().st_mode) == 0o660

        statuses, watchdogs = [], 0
        while watchdogs < 3 or not any("disconnected" in s for s in statuses):
            message = receive(systemd_socket)
            assert "READY" not in message and "STOPPING" not in message, message
            watchdogs += message.get("WATCHDOG") == "1"
            if "STATUS" in message:
                statuses.append(message["STATUS"])
        assert any("no-adc-here" in s for s in statuses), "STATUS should name the device"

        daemon.send_signal(signal.SIGTERM)
        message = receive(systemd_socket)
        while "STOPPING" not in message:
            assert message.get("WATCHDOG") == "1", message
            message = receive(systemd_socket)
        assert message["STOPPING"] == "1"
        _, stderr = daemon.communicate(timeout=15)  # TimeoutStopSec=15s in the unit
    finally:
        if daemon.poll() is None:
            daemon.kill()
            daemon.communicate()
    assert daemon.returncode == 0, stderr
    assert "Traceback" not in stderr
    assert not ipc_socket.exists(), "the daemon should remove its socket on a clean stop"
