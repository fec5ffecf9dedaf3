"""CAN transport (python-can) behind ``SampleSource``: messages through a ``DbcCodec``."""

from __future__ import annotations

import errno
import time
from pathlib import Path

import can

from drivers.codecs.dbc import DbcCodec
from drivers.errors import DeviceLost
from drivers.health import HealthCounters
from drivers.sample import Sample
from drivers.sensor_model import SensorModel
from drivers.source import SampleSource

_ERRNO_REASONS = {errno.ENETDOWN: "enetdown", errno.ENODEV: "enodev", errno.ENXIO: "enodev"}
# Drain at most this many queued messages per read, so one call stays short.
MAX_BATCH = 1024
# A message timestamp further than this from "now" is not on the host's wall clock
# (some interfaces count from boot); stamp such messages with the receipt time instead.
_MAX_TIMESTAMP_SKEW_S = 10.0


class CanSource(SampleSource):
    """Samples from a python-can bus. Build with ``CanSource.open`` (or
    ``drivers.source.open_can_source``)."""

    def __init__(
        self,
        bus: can.BusABC,
        codec: DbcCodec,
        *,
        sensor: SensorModel,
        owns_bus: bool,
        description: str,
    ) -> None:
        self.health: HealthCounters = codec.health
        self.sensor = sensor
        self.codec = codec
        self.description = description
        self.raw_recorder = None
        self._bus = bus
        self._owns_bus = owns_bus
        self._closed = False
        self._pending_loss: DeviceLost | None = None

    @classmethod
    def open(
        cls,
        *,
        interface: str | None = None,
        channel: str | None = None,
        sensor: SensorModel | None = None,
        dbc: str | Path | None = None,
        message: str | int | None = None,
        signals: dict[str, str] | None = None,
        bitrate: int | None = None,
        bus: can.BusABC | None = None,
        bus_options: dict | None = None,
    ) -> CanSource:
        codec = DbcCodec(dbc, message=message, signals=signals)
        owns_bus = bus is None
        if bus is None:
            kwargs = dict(bus_options or {})
            if bitrate is not None:
                kwargs["bitrate"] = bitrate
            try:
                bus = can.Bus(interface=interface, channel=channel, **kwargs)
            except (can.CanError, OSError, ValueError, TimeoutError) as exc:
                raise DeviceLost(
                    f"CAN {interface}:{channel}: cannot open bus: {exc}", reason="open_failed"
                ) from None
            description = f"CAN {interface}:{channel}"
        else:
            description = f"CAN {bus.channel_info}"
        description += f" (id {codec.frame_id:#x}, {codec.message.name})"
        return cls(
            bus,
            codec,
            sensor=sensor if sensor is not None else SensorModel.default(),
            owns_bus=owns_bus,
            description=description,
        )

    def _lost(self, exc: BaseException) -> DeviceLost:
        code = getattr(exc, "error_code", None) or getattr(exc, "errno", None)
        reason = _ERRNO_REASONS.get(code, "closed" if "closed" in str(exc) else "can_error")
        self.health.disconnects += 1
        return DeviceLost(f"{self.description}: device lost ({exc})", reason=reason)

    def read(self, timeout: float) -> list[Sample]:
        if self._pending_loss is not None:
            loss, self._pending_loss = self._pending_loss, None
            raise loss
        if self._closed:
            raise DeviceLost(f"{self.description}: source is closed", reason="closed")
        recv = self._bus.recv
        decode = self.codec.decode
        convert = self.sensor.convert
        recorder = self.raw_recorder
        health = self.health
        bus_off_before = health.bus_off
        out: list[Sample] = []
        deadline = time.monotonic() + max(timeout, 0.0)
        wait = max(timeout, 0.0)
        while True:
            try:
                msg = recv(wait)
                if msg is None:
                    return out
                # One clock pair per batch maps message timestamps onto the monotonic clock.
                now_wall = time.time()
                now_mono = time.monotonic_ns()
                n = 0
                while msg is not None:
                    if recorder is not None:
                        recorder.write_message(msg)
                    frame = decode(msg)
                    if frame is not None:
                        ts = msg.timestamp
                        if not ts or abs(now_wall - ts) > _MAX_TIMESTAMP_SKEW_S:
                            ts = now_wall
                        counts = frame.counts
                        out.append(
                            Sample(
                                frame.seq,
                                None,
                                now_mono - int((now_wall - ts) * 1e9),
                                ts,
                                counts,
                                frame.status,
                                *convert(*counts),
                            )
                        )
                    n += 1
                    if n >= MAX_BATCH:
                        break
                    msg = recv(0.0)
            except can.CanOperationError as exc:
                raise self._lost(exc) from None
            except OSError as exc:
                raise self._lost(exc) from None
            if health.bus_off != bus_off_before:
                loss = DeviceLost(f"{self.description}: bus off", reason="bus_off")
                health.disconnects += 1
                if not out:
                    raise loss
                self._pending_loss = loss  # hand over what arrived first
                return out
            if out:
                return out
            wait = deadline - time.monotonic()
            if wait <= 0:
                return out

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._owns_bus:
            self._bus.shutdown()
