"""The acquisition daemon, its capture-log format, IPC client and the ``lvdtctl`` CLI.

Kept import-light: ``calib`` imports ``lvdt_daemon.capture_log`` and must not pull in the
drivers or the daemon through this file.
"""

__version__ = "0.1.0"
