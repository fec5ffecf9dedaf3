"""The udev rule for /dev/lvdt-adc: syntax per udev(7), the keys it must set, and agreement
with the service, the sysusers file and the daemon's default port.

``udevadm verify`` (systemd >= 254) checks the syntax where installed; the parser below runs
everywhere and also catches what udev would silently accept (a match that can never be true).
"""

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from lvdt_daemon.settings import Settings

ROOT = Path(__file__).resolve().parents[2]
RULES = ROOT / "udev" / "90-lvdt-adc.rules"
SERVICE = ROOT / "systemd" / "lvdtd.service"
SYSUSERS = ROOT / "systemd" / "lvdt.sysusers.conf"

TOKEN = re.compile(r'\s*([A-Z_]+)(?:\{([^}]+)\})?\s*(==|!=|\+=|-=|:=|=)\s*"([^"]*)"\s*(,|$)')
MATCH_OPS = {"==", "!="}
ASSIGN_OPS = {"=", "+=", "-=", ":="}
MATCH_ONLY = {
    "ACTION",
    "DEVPATH",
    "KERNEL",
    "KERNELS",
    "SUBSYSTEM",
    "SUBSYSTEMS",
    "DRIVER",
    "DRIVERS",
    "ATTRS",
    "TAGS",
    "TEST",
    "PROGRAM",
    "RESULT",
    "CONST",
}
ASSIGN_ONLY = {"OWNER", "GROUP", "MODE", "RUN", "LABEL", "GOTO", "IMPORT", "OPTIONS", "SECLABEL"}
EITHER = {"NAME", "SYMLINK", "ATTR", "SYSCTL", "ENV", "TAG"}
NEEDS_ATTRIBUTE = {"ATTR", "ATTRS", "ENV", "SYSCTL", "CONST"}
OPTIONAL_ATTRIBUTE = {"TEST", "IMPORT", "RUN"}


def parse_rule(line: str, where: str) -> list[tuple[str, str | None, str, str]]:
    """One rule line -> [(key, attribute, operator, value)], asserting udev(7) syntax."""
    out, position = [], 0
    while position < len(line):
        token = TOKEN.match(line, position)
        assert token, f"{where}: cannot parse from column {position + 1}: {line[position:]!r}"
        key, attribute, op, value, _ = token.groups()
        assert key in MATCH_ONLY | ASSIGN_ONLY | EITHER, f"{where}: unknown key {key}"
        if key in MATCH_ONLY:
            assert op in MATCH_OPS, f"{where}: {key} is a match key, {op} assigns"
        if key in ASSIGN_ONLY:
            assert op in ASSIGN_OPS, f"{where}: {key} is assigned, {op} compares"
        if key in NEEDS_ATTRIBUTE:
            assert attribute, f"{where}: {key} needs {{attribute}}"
        elif key not in OPTIONAL_ATTRIBUTE:
            assert attribute is None, f"{where}: {key} takes no {{attribute}}"
        out.append((key, attribute, op, value))
        position = token.end()
    return out


def rules(*, include_commented_alternatives: bool = False):
    """Every rule in the file as (line number, tokens); commented rules start with '#KEY'."""
    found = []
    for number, raw in enumerate(RULES.read_text().splitlines(), start=1):
        line = raw.strip()
        assert not line.endswith("\\"), f"line {number}: continuation lines not expected"
        if include_commented_alternatives and re.match(r"#[A-Z]+[{=!]", line):
            line = line[1:]
        if not line or line.startswith("#"):
            continue
        found.append((number, parse_rule(line, f"{RULES.name}:{number}")))
    return found


def as_dict(tokens):
    return {
        (key if attribute is None else f"{key}{{{attribute}}}"): (op, value)
        for key, attribute, op, value in tokens
    }


def test_every_rule_parses_including_the_commented_alternative():
    all_rules = rules(include_commented_alternatives=True)
    assert len(all_rules) == 2
    assert len(rules()) == 1


def test_parser_rejects_what_udev_would_misread():
    """Guards the syntax test: the common mistakes must be caught."""
    bad = [
        'SUBSYSTEM="tty", SYMLINK+="x"',  # assignment where a match was meant
        'SUBSYSTEM=="tty" SYMLINK+="x"',  # missing comma
        'SUBSYSTEM=="tty", GROUP=="lvdt"',  # comparison where an assignment was meant
        "SUBSYSTEM==tty",  # unquoted value
        'ATTRS{idVendor=="0403"',  # unclosed attribute
    ]
    for line in bad:
        with pytest.raises(AssertionError):
            parse_rule(line, "bad")


def test_adc_gets_a_stable_symlink_group_and_mode():
    ((_, tokens),) = rules()
    rule = as_dict(tokens)
    assert rule["SUBSYSTEM"] == ("==", "tty")
    # sysfs prints USB ids as four lowercase hex digits; udev compares strings exactly.
    for key in ("ATTRS{idVendor}", "ATTRS{idProduct}"):
        op, value = rule[key]
        assert op == "==" and re.fullmatch(r"[0-9a-f]{4}", value), f"{key}={value!r}"
    op, serial = rule["ATTRS{serial}"]
    assert op == "==" and serial and not any(c in serial for c in "*?[")
    assert rule["SYMLINK"] == ("+=", "lvdt-adc")
    assert rule["GROUP"] == ("=", "lvdt")
    assert rule["MODE"] == ("=", "0660")
    assert rule["TAG"] == ("+=", "systemd")


def test_commented_alternative_only_adds_systemd_wants():
    active, alternative = (
        as_dict(tokens) for _, tokens in rules(include_commented_alternatives=True)
    )
    wants = alternative.pop("ENV{SYSTEMD_WANTS}")
    assert wants == ("+=", "lvdtd.service")
    assert alternative == active


def test_rule_agrees_with_the_service_the_user_and_the_daemon_default():
    ((_, tokens),) = rules()
    rule = as_dict(tokens)
    assert Settings().device.port == "/dev/" + rule["SYMLINK"][1]
    group = rule["GROUP"][1]
    assert f"\nGroup={group}\n" in SERVICE.read_text()
    assert re.search(rf"^u\s+{group}\s", SYSUSERS.read_text(), re.MULTILINE)
    # USB-serial adapters are ttyUSB (usb-serial drivers) or ttyACM (CDC ACM): both allowed.
    assert "DeviceAllow=char-ttyUSB rw" in SERVICE.read_text()
    assert "DeviceAllow=char-ttyACM rw" in SERVICE.read_text()


@pytest.mark.skipif(shutil.which("udevadm") is None, reason="udevadm is not installed")
def test_udevadm_verify_accepts_the_rules():
    help_text = subprocess.run(["udevadm", "--help"], capture_output=True, text=True).stdout
    if "verify" not in help_text:
        pytest.skip("this udevadm has no 'verify' (systemd < 254)")
    result = subprocess.run(["udevadm", "verify", str(RULES)], capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr
