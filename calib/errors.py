"""The one exception type of the calibration stage."""

from __future__ import annotations


class CalibError(ValueError):
    """Bad calibration input or data the method cannot use.

    The message names what is wrong and where (file, field or line, parameter names), so a
    person can act on it; ``lvdtctl`` prints it as one line and exits 1.
    """
