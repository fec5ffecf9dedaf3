"""``lvdtctl``: the command-line interface. See ``lvdt_daemon.cli.app``."""

from lvdt_daemon.cli.app import app, main

__all__ = ["app", "main"]
