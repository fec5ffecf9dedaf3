"""Malformed and invalid requests: each gets an error reply naming the problem, the daemon
keeps serving, and nothing is written. The sensor is connected and settled throughout, so a
request wrongly accepted as a capture *would* write a log line."""

from __future__ import annotations

import json
import socket

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lvdt_daemon.protocol import PROTOCOL

SETTINGS = settings(max_examples=30, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])


class RawConnection:
    """A client speaking raw bytes, to send what the client library never would."""

    def __init__(self, path) -> None:
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.settimeout(10)
        self.sock.connect(str(path))
        self.buf = b""
        hello = self.read()
        assert hello["class"] == "hello" and hello["protocol"] == PROTOCOL

    def read(self) -> dict:
        while b"\n" not in self.buf:
            chunk = self.sock.recv(65536)
            assert chunk, "the daemon closed the connection"
            self.buf += chunk
        line, self.buf = self.buf.split(b"\n", 1)
        return json.loads(line)

    def ask(self, data: bytes) -> dict:
        self.sock.sendall(data)
        return self.read()

    def close(self) -> None:
        self.sock.close()


def _assert_rejected(daemon, client, data: bytes, *expected: str) -> dict:
    conn = RawConnection(daemon.settings.daemon.socket)
    try:
        reply = conn.ask(data)
        assert reply["class"] == "error", reply
        for text in expected:
            assert text in reply["error"], reply["error"]
        # The same connection still works after the bad line.
        assert conn.ask(b'{"cmd": "status"}\n')["class"] == "status"
    finally:
        conn.close()
    # ... and so does the next client.
    assert client.status()["state"] == "connected"
    return reply


def _nothing_written(daemon) -> None:
    assert daemon.sessions.current is None
    assert list(daemon.settings.daemon.log_dir.glob("*.jsonl")) == []


def _not_json(data: bytes) -> bool:
    try:
        json.loads(data)
    except ValueError:
        return True
    return False


def test_lines_that_are_not_json(pty_daemon):
    daemon, client, _, _ = pty_daemon

    @SETTINGS
    @given(st.binary(min_size=1, max_size=300).map(lambda b: b.replace(b"\n", b" "))
           # The daemon strips ASCII whitespace (\v, \f too) around a line, as here.
           .filter(lambda b: b.strip() and _not_json(b.strip())))
    def check(data):
        _assert_rejected(daemon, client, data + b"\n", "request is not")

    check()
    _nothing_written(daemon)


_WRONG_VALUES = st.one_of(
    st.text(max_size=10), st.booleans(), st.dictionaries(st.text(max_size=3), st.integers(),
                                                          max_size=2),
    st.lists(st.text(max_size=3), min_size=1, max_size=6),
)


def test_wrong_types(pty_daemon):
    daemon, client, _, _ = pty_daemon
    fields = st.sampled_from(["joints_deg", "force", "timeout_s", "station"])

    @SETTINGS
    @given(field=fields, value=_WRONG_VALUES)
    def check(field, value):
        if field == "station" and isinstance(value, str) and 1 <= len(value):
            value = 17  # a string is a valid station name; a number is not
        if field == "force" and isinstance(value, bool):
            value = "yes"  # a boolean is valid; a word is not
        request = {"cmd": "capture", "joints_deg": [0.0] * 6, field: value}
        _assert_rejected(daemon, client, json.dumps(request).encode() + b"\n",
                         "invalid capture request", field)

    check()
    _nothing_written(daemon)


def test_non_finite_joints(pty_daemon):
    daemon, client, _, _ = pty_daemon

    @SETTINGS
    @given(index=st.integers(0, 5), bad=st.sampled_from(["NaN", "Infinity", "-Infinity",
                                                         "1e999"]))
    def check(index, bad):
        joints = ["0.0"] * 6
        joints[index] = bad
        line = ('{"cmd": "capture", "joints_deg": [' + ", ".join(joints) + "]}\n").encode()
        reply = _assert_rejected(daemon, client, line)
        assert "NaN" in reply["error"] or "finite" in reply["error"] or "Infinity" in \
            reply["error"], reply

    check()
    _nothing_written(daemon)


def test_wrong_joint_count(pty_daemon):
    daemon, client, _, _ = pty_daemon

    @SETTINGS
    @given(st.lists(st.floats(-180, 180), min_size=1, max_size=64).filter(lambda j: len(j) != 6))
    def check(joints):
        line = json.dumps({"cmd": "capture", "joints_deg": joints}).encode() + b"\n"
        _assert_rejected(daemon, client, line, f"joints_deg has {len(joints)} values",
                         "the robot has 6")

    check()
    _nothing_written(daemon)


def test_unknown_commands_and_fields(pty_daemon):
    daemon, client, _, _ = pty_daemon
    cases = [
        (b'{"joints_deg": [0, 0, 0, 0, 0, 0]}\n', "no 'cmd'"),
        (b'{"cmd": "format_disk"}\n', "unknown cmd 'format_disk'"),
        (b'{"cmd": "capture", "joints": [0, 0, 0, 0, 0, 0]}\n', "joints: Extra inputs"),
        (b'[{"cmd": "capture"}]\n', "must be a JSON object"),
        (b"[" * 30000 + b"]" * 30000 + b"\n", "nested too deeply"),  # RecursionError
        (b'{"cmd": "note", "text": ' + b"{\"a\": " * 9000 + b"1" + b"}" * 9001 + b"\n",
         "nested too deeply"),
        (b'{"cmd": "watch", "rate_hz": 0}\n', "rate_hz"),
        (b'{"cmd": "watch", "rate_hz": 1e-300}\n', "rate_hz: Input should be greater than "
         "or equal to 0.0166"),  # its period overflowed select() and killed the handler
        (b'{"cmd": "session_open", "name": "../../etc/passwd"}\n', "session name"),
        (b'{"cmd": "session_close"}\n', "no session is open"),
        (b'{"cmd": "capture", "joints_deg": [0, 0, 0, 0, 0, 0], "id": 7, "force": "no"}\n',
         "force"),
    ]
    for data, expected in cases:
        reply = _assert_rejected(daemon, client, data, expected)
    assert reply["id"] == 7  # the request id comes back with the error
    _nothing_written(daemon)


def test_huge_lines(pty_daemon):
    daemon, client, _, _ = pty_daemon
    limit = daemon.settings.daemon.max_request_bytes

    @settings(max_examples=4, deadline=None)
    @given(extra=st.integers(1, 3 * limit), chunked=st.booleans())
    def check(extra, chunked):
        tag = "x" * (limit + extra)
        line = json.dumps({"cmd": "capture", "joints_deg": [0.0] * 6, "tag": tag}).encode()
        conn = RawConnection(daemon.settings.daemon.socket)
        try:
            if chunked:  # arrives in pieces, as over a slow link
                for i in range(0, len(line), 4096):
                    conn.sock.sendall(line[i:i + 4096])
                conn.sock.sendall(b"\n")
            else:
                conn.sock.sendall(line + b"\n")
            reply = conn.read()
            assert reply["class"] == "error" and f"longer than {limit} bytes" in reply["error"]
            # The rest of the long line is skipped; the next request is served.
            assert conn.ask(b'{"cmd": "poll"}\n')["class"] == "poll"
        finally:
            conn.close()

    check()
    _nothing_written(daemon)


def test_a_daemon_bug_in_one_request_is_an_error_reply_not_a_lost_connection(pty_daemon,
                                                                               monkeypatch):
    daemon, client, _, _ = pty_daemon

    def broken_status():
        raise KeyError("ring")

    monkeypatch.setattr(daemon, "status", broken_status)
    conn = RawConnection(daemon.settings.daemon.socket)
    try:
        reply = conn.ask(b'{"cmd": "status", "id": 3}\n')
        assert reply == {"class": "error", "id": 3,
                         "error": "daemon internal error serving status: KeyError: 'ring'"}
        assert conn.ask(b'{"cmd": "poll"}\n')["class"] == "poll"  # same connection, still up
    finally:
        conn.close()
