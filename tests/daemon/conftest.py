"""Shared fixtures: a daemon running in this process against a simulated ADC.

The ADC is ``drivers.sim`` emitting the real wire protocol on a real pty (or on python-can's
``virtual`` bus); the daemon opens it through its normal settings path; clients talk to it
through the real Unix socket. After each test no daemon thread may be left running.
"""

from __future__ import annotations

import contextlib
import dataclasses
import tempfile
import threading
import time
from pathlib import Path

import pytest

from drivers.sensor_model import SensorModel
from drivers.sim import SimulatedAdc, SimulatedPtyDevice
from lvdt_daemon.client import Client
from lvdt_daemon.daemon import Daemon
from lvdt_daemon.settings import load_settings

BALL_MM = (0.8, -1.2, 0.4)
NOISE_MM = 0.001
JOINTS = [0.0, 30.1, 10.2, 0.0, 40.0, 0.0]

# What the daemon believes: the simulator's sensor, with a measuring range narrower than the
# ADC's full scale so "out of range" can be told apart from "saturated".
DAEMON_SENSOR = dataclasses.replace(SensorModel.identity(serial="SIM-1"),
                                    range_min_mm=(-2.25,) * 3, range_max_mm=(2.25,) * 3)

# Fast enough for tests; the daemon's defaults are for the cell.
FAST = {
    "reconnect_interval_s": 0.2,
    "silent_timeout_s": 1.0,
    "settle_window_s": 0.1,
    "settle_timeout_s": 2.0,
}


@pytest.fixture
def short_dir():
    """A directory with a short path (AF_UNIX paths are limited to 107 bytes)."""
    with tempfile.TemporaryDirectory(prefix="lvdtd-") as d:
        yield Path(d)


@pytest.fixture(autouse=True)
def no_daemon_thread_leaks():
    yield
    deadline = time.monotonic() + 3
    while True:
        alive = [t.name for t in threading.enumerate()
                 if t.name.startswith("lvdtd-") and t.is_alive()]
        if not alive or time.monotonic() > deadline:
            break
        time.sleep(0.05)
    assert not alive, f"daemon threads left running: {alive}"


def make_adc(*, rate_hz: float = 1000.0, position=None) -> SimulatedAdc:
    adc = SimulatedAdc(SensorModel.identity(serial="SIM-1"), rate_hz=rate_hz,
                       noise_mm=NOISE_MM, seed=1, position=position)
    if position is None:
        adc.set_position(BALL_MM)
    return adc


def settings_for(directory: Path, *, config_file: Path | None = None, **overrides):
    """Settings for a daemon in ``directory``, reading the simulator's sensor from a file."""
    sensor = directory / "sensor.toml"
    sensor.write_text(DAEMON_SENSOR.to_toml())
    values = {"socket": str(directory / "lvdtd.sock"), "log_dir": str(directory / "logs"),
              "sensor": str(sensor), **FAST, **overrides}
    return load_settings(config_file, env={}, overrides=values)


@contextlib.contextmanager
def running_daemon(settings, **kw):
    daemon = Daemon(settings, **kw)
    daemon.start()
    try:
        yield daemon
    finally:
        daemon.stop()


def wait_until(predicate, timeout_s: float = 10.0, what: str = "condition"):
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.02)


def wait_connected(client: Client, timeout_s: float = 10.0) -> None:
    wait_until(lambda: client.status()["state"] == "connected" and
               client.status()["samples"] > 200, timeout_s, "the device to connect")


@pytest.fixture
def pty_adc(short_dir):
    """A simulated binary-protocol ADC on a pty, reachable through a udev-like link."""
    adc = make_adc()
    device = SimulatedPtyDevice(adc, protocol="binary", link_path=short_dir / "adc")
    device.start()
    yield adc, device
    device.stop()


@pytest.fixture
def pty_daemon(short_dir, pty_adc):
    """A daemon reading the pty ADC; yields (daemon, client, adc, device)."""
    adc, device = pty_adc
    settings = settings_for(short_dir, port=device.path)
    with running_daemon(settings) as daemon, Client(settings.daemon.socket) as client:
        wait_connected(client)
        yield daemon, client, adc, device


def capture_lines(daemon) -> list[str]:
    """The open session's capture lines as on disk now (events may come and go)."""
    session = daemon.sessions.current
    if session is None:
        return []
    return [line for line in session.path.read_text().splitlines()
            if line.startswith('{"kind": "capture"')]
