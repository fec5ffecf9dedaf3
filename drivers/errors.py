"""The drivers' exceptions. Every error a user can act on derives from ``LvdtError``."""


class LvdtError(Exception):
    """Base of the project's user-facing errors (the CLI prints these as one line)."""


class SensorFileError(LvdtError, ValueError):
    """A sensor calibration file is missing, malformed or fails validation.

    The message names the file and the field.
    """


class ConfigError(LvdtError, ValueError):
    """A transport or codec configuration is invalid (bad URL, unknown DBC signal, ...)."""


class DeviceLost(LvdtError, OSError):
    """The device went away: EOF, EIO or ENODEV on serial, ENETDOWN or bus-off on CAN.

    The daemon catches this, reports ``disconnected`` and reopens the device later.
    ``reason`` is a short machine-readable word ("eof", "eio", "enodev", "enetdown",
    "bus_off", "open_failed").
    """

    def __init__(self, message: str, *, reason: str = "lost") -> None:
        super().__init__(message)
        self.reason = reason
