"""Shared fixtures for the driver tests: leak checks, sensor models, short paths."""

from __future__ import annotations

import threading
import time

import pytest

from drivers.sensor_model import SensorModel


@pytest.fixture(autouse=True)
def no_leaked_threads_or_buses():
    """Every simulator thread and python-can virtual bus a test opens must be closed by it."""
    import can.interfaces.virtual as virtual

    threads_before = set(threading.enumerate())
    channels_before = {k: len(v) for k, v in virtual.channels.items()}
    yield
    deadline = time.monotonic() + 2.0
    while True:
        leaked = [
            t
            for t in threading.enumerate()
            if t not in threads_before and t.is_alive() and t.name.startswith("sim-")
        ]
        if not leaked or time.monotonic() > deadline:
            break
        time.sleep(0.01)
    assert not leaked, f"simulator threads left running: {[t.name for t in leaked]}"
    channels_after = {k: len(v) for k, v in virtual.channels.items()}
    grown = {k: n for k, n in channels_after.items() if n > channels_before.get(k, 0)}
    assert not grown, f"virtual CAN buses left open on channels {sorted(grown)}"


@pytest.fixture
def skewed_sensor() -> SensorModel:
    """A sensor whose probes are not orthogonal, with offsets and unequal gains."""
    return SensorModel(
        serial="TRUE-1",
        gain_mm_per_count=(8.0e-5, -7.5e-5, 7.8e-5),
        offset_counts=(120.0, -340.0, 55.0),
        cross_axis=((1.0, 0.02, -0.01), (0.015, 0.998, 0.03), (-0.02, 0.01, 1.0)),
    )


def _read_samples(source, n: int, *, limit_s: float = 5.0) -> list:
    """At least n samples from a source, failing after limit_s (a test never hangs)."""
    out: list = []
    deadline = time.monotonic() + limit_s
    while len(out) < n and time.monotonic() < deadline:
        out += source.read(0.2)
    assert len(out) >= n, f"only {len(out)} of {n} samples arrived"
    return out


@pytest.fixture
def read_samples():
    return _read_samples


def _read_until(source, condition, *, limit_s: float = 5.0) -> list:
    """Samples read until ``condition(source)`` holds (faults injected now reach the reader
    after whatever the device had already queued); fails after limit_s."""
    out: list = []
    deadline = time.monotonic() + limit_s
    while not condition(source) and time.monotonic() < deadline:
        out += source.read(0.2)
    assert condition(source), f"condition not met after {limit_s} s: {source.health}"
    return out


@pytest.fixture
def read_until():
    return _read_until
