"""The sample types shared by codecs, transports, the daemon and the simulator.

``Frame`` is what a codec decodes from the wire (no clocks, no physics); ``Sample`` is a
frame stamped with host times and converted to the ball-centre position by a SensorModel.
"""

from __future__ import annotations

from dataclasses import dataclass

# Status bits, identical in every protocol (spec/wire-protocols.md).
STATUS_SATURATED = (0x01, 0x02, 0x04)  # channel 0/1/2 ADC over-range
STATUS_REF_FAULT = 0x08
STATUS_EXCITATION_FAULT = 0x10
STATUS_FAULT_MASK = 0x1F  # any of bits 0-4: never used for a capture


@dataclass(frozen=True, slots=True)
class Frame:
    """One decoded ADC sample as it came off the wire.

    ``device_time_us`` is None for protocols that carry no device clock (CAN).
    ``seq`` is the raw counter, already reduced to the protocol's modulus.
    """

    seq: int
    device_time_us: int | None
    counts: tuple[int, int, int]
    status: int


@dataclass(frozen=True, slots=True)
class Sample:
    """A frame received at a known host time, with the ball centre in the sensor frame.

    ``host_monotonic_ns`` is ``time.monotonic_ns()`` at receipt (used for pairing and
    settling); ``wall_time`` is ``time.time()`` at receipt (for logs). ``in_range`` holds
    one flag per axis: False when that axis of ``xyz_mm`` lies outside the sensor file's
    measuring range.
    """

    seq: int
    device_time_us: int | None
    host_monotonic_ns: int
    wall_time: float
    counts: tuple[int, int, int]
    status: int
    xyz_mm: tuple[float, float, float]
    in_range: tuple[bool, bool, bool]

    @property
    def faulted(self) -> bool:
        """True if any saturation or fault status bit (0-4) is set."""
        return bool(self.status & STATUS_FAULT_MASK)

    @property
    def usable(self) -> bool:
        """True if the sample may go into a capture: no fault bit, every axis in range."""
        return not (self.status & STATUS_FAULT_MASK) and all(self.in_range)
