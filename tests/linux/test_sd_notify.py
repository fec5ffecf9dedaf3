"""sd_notify against a real AF_UNIX datagram socket bound where NOTIFY_SOCKET points."""

import logging
import os
import shutil
import socket
import subprocess
import uuid

import pytest

from lvdt_daemon.sd_notify import SystemdNotifier, notify_address


@pytest.fixture
def notify_socket(tmp_path):
    """A bound datagram socket standing in for systemd's; yields (socket, NOTIFY_SOCKET)."""
    path = tmp_path / "notify"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    sock.settimeout(2.0)
    yield sock, str(path)
    sock.close()


def receive(sock: socket.socket) -> str:
    return sock.recv(4096).decode("utf-8")


def test_ready_status_watchdog_stopping_arrive_in_order(notify_socket):
    sock, address = notify_socket
    with SystemdNotifier({"NOTIFY_SOCKET": address}) as notifier:
        assert notifier.enabled
        assert notifier.ready()
        assert notifier.status("device connected, 1000 samples/s")
        assert notifier.watchdog()
        assert notifier.stopping()
    assert receive(sock) == "READY=1"
    assert receive(sock) == "STATUS=device connected, 1000 samples/s"
    assert receive(sock) == "WATCHDOG=1"
    assert receive(sock) == "STOPPING=1"


def test_ready_and_stopping_carry_a_status_in_the_same_datagram(notify_socket):
    sock, address = notify_socket
    notifier = SystemdNotifier({"NOTIFY_SOCKET": address})
    notifier.ready(status="listening; device disconnected")
    notifier.stopping(status="SIGTERM")
    assert receive(sock).split("\n") == ["READY=1", "STATUS=listening; device disconnected"]
    assert receive(sock).split("\n") == ["STOPPING=1", "STATUS=SIGTERM"]
    notifier.close()


def test_a_newline_in_the_status_cannot_inject_another_assignment(notify_socket):
    sock, address = notify_socket
    notifier = SystemdNotifier({"NOTIFY_SOCKET": address})
    notifier.status("bad\nREADY=1")
    assert receive(sock) == "STATUS=bad READY=1"
    notifier.close()


def test_abstract_socket_named_with_at_sign():
    name = f"lvdt-test-{uuid.uuid4().hex}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind("\0" + name)
    sock.settimeout(2.0)
    try:
        notifier = SystemdNotifier({"NOTIFY_SOCKET": "@" + name})
        assert notifier.watchdog()
        assert receive(sock) == "WATCHDOG=1"
        notifier.close()
    finally:
        sock.close()


def test_reads_the_process_environment_by_default(notify_socket, monkeypatch):
    sock, address = notify_socket
    monkeypatch.setenv("NOTIFY_SOCKET", address)
    monkeypatch.setenv("WATCHDOG_USEC", "3000000")
    monkeypatch.setenv("WATCHDOG_PID", str(os.getpid()))
    notifier = SystemdNotifier()
    assert notifier.watchdog_interval_s == pytest.approx(1.5)
    notifier.ready()
    assert receive(sock) == "READY=1"
    notifier.close()


def test_no_op_outside_systemd(monkeypatch):
    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    monkeypatch.delenv("WATCHDOG_USEC", raising=False)
    notifier = SystemdNotifier()
    assert not notifier.enabled
    assert notifier.watchdog_interval_s is None
    assert notifier.ready() is False
    assert notifier.status("x") is False
    assert notifier.watchdog() is False
    assert notifier.stopping() is False


@pytest.mark.parametrize("value", ["", "relative/notify", "@", "vsock:2:1234"])
def test_unusable_addresses_disable_notification(value):
    assert notify_address(value) is None
    assert SystemdNotifier({"NOTIFY_SOCKET": value}).ready() is False


def test_send_failure_is_logged_once_and_never_raised(tmp_path, caplog):
    notifier = SystemdNotifier({"NOTIFY_SOCKET": str(tmp_path / "nobody-listens")})
    with caplog.at_level(logging.DEBUG, logger="lvdt_daemon.sd_notify"):
        assert notifier.ready() is False
        assert notifier.watchdog() is False
        assert notifier.watchdog() is False
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1
    assert "sd_notify send to NOTIFY_SOCKET failed" in warnings[0].getMessage()
    notifier.close()


def test_sends_resume_when_the_socket_appears_after_a_failure(tmp_path):
    path = tmp_path / "late"
    notifier = SystemdNotifier({"NOTIFY_SOCKET": str(path)})
    assert notifier.watchdog() is False
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    sock.settimeout(2.0)
    try:
        assert notifier.watchdog() is True
        assert receive(sock) == "WATCHDOG=1"
    finally:
        sock.close()
        notifier.close()


@pytest.mark.parametrize(
    ("env", "expected_s"),
    [
        ({}, None),
        ({"WATCHDOG_USEC": "20000000"}, 10.0),
        ({"WATCHDOG_USEC": "20000000", "WATCHDOG_PID": "4242"}, 10.0),
        ({"WATCHDOG_USEC": "20000000", "WATCHDOG_PID": "1"}, None),
        ({"WATCHDOG_USEC": "20000000", "WATCHDOG_PID": "me"}, None),
        ({"WATCHDOG_USEC": "soon"}, None),
        ({"WATCHDOG_USEC": "0"}, None),
        ({"WATCHDOG_USEC": "-5"}, None),
    ],
)
def test_watchdog_interval_is_half_the_period_for_this_process(env, expected_s):
    notifier = SystemdNotifier(env, pid=4242)
    assert notifier.watchdog_interval_s == expected_s


@pytest.mark.skipif(shutil.which("systemd-notify") is None, reason="systemd-notify not installed")
def test_datagram_matches_what_systemd_notify_sends(notify_socket):
    """The reference client and ours put the same bytes on the wire for READY + STATUS."""
    sock, address = notify_socket
    subprocess.run(
        ["systemd-notify", "--no-block", "--ready", "--status=listening"],
        env={"NOTIFY_SOCKET": address, "PATH": os.environ.get("PATH", "")},
        check=False,
        capture_output=True,
        timeout=10,
    )
    reference = sock.recv(4096)
    with SystemdNotifier({"NOTIFY_SOCKET": address}) as notifier:
        notifier.ready(status="listening")
    assert sock.recv(4096) == reference
