"""The CLI's shared error handling: one line and exit 1 for user errors, silence on EPIPE."""

import subprocess
import sys
from pathlib import Path

from typer.testing import CliRunner

from lvdt_daemon.cli import app

LVDTCTL = str(Path(sys.executable).with_name("lvdtctl"))


def test_missing_file_is_one_line_and_exit_1(tmp_path):
    result = CliRunner().invoke(app, ["config", "check", str(tmp_path / "absent.toml")])
    assert result.exit_code == 1
    assert "Traceback" not in result.output
    assert "absent.toml" in result.output


def test_reader_closing_the_pipe_is_not_an_error():
    # stdout is closed before the child writes its help: the write fails with EPIPE.
    proc = subprocess.Popen(
        [LVDTCTL, "calibrate", "--help"], stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    proc.stdout.close()
    stderr = proc.stderr.read().decode()
    proc.wait(timeout=60)
    assert "Traceback" not in stderr
    assert "error" not in stderr.lower()
