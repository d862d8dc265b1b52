"""sd_notify against a real AF_UNIX datagram socket standing in for systemd."""

from __future__ import annotations

import logging
import os
import socket
import tempfile
import uuid
from pathlib import Path

import pytest

from companion.notify import Notifier


@pytest.fixture
def systemd():
    """A bound datagram socket in a short temp dir (AF_UNIX paths are limited to 108 bytes)."""
    with tempfile.TemporaryDirectory(prefix="chase-notify-") as tmp:
        path = os.path.join(tmp, "notify.sock")
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        sock.bind(path)
        sock.settimeout(1.0)  # only a safety net: every datagram is already queued when read
        try:
            yield path, sock
        finally:
            sock.close()


def _received(sock: socket.socket) -> list[str]:
    out = []
    sock.setblocking(False)
    try:
        while True:
            out.append(sock.recv(4096).decode("utf-8"))
    except BlockingIOError:
        return out


def test_ready_watchdog_status_and_stopping_arrive_as_sd_notify_datagrams(systemd):
    path, sock = systemd
    with Notifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "2000000"}) as notifier:
        assert notifier.enabled and notifier.watchdog_interval_s == 2.0
        assert notifier.ready("link up")
        assert notifier.watchdog()
        assert notifier.status("chasing")
        assert notifier.stopping("landing on SIGTERM")
    assert _received(sock) == [
        "READY=1\nSTATUS=link up",
        "WATCHDOG=1",
        "STATUS=chasing",
        "STOPPING=1\nSTATUS=landing on SIGTERM",
    ]


def test_every_call_is_a_no_op_without_notify_socket(systemd):
    _, sock = systemd
    notifier = Notifier({"WATCHDOG_USEC": "2000000"})
    assert not notifier.enabled
    assert not notifier.watchdog_enabled
    assert (notifier.ready(), notifier.watchdog(), notifier.status("x"), notifier.stopping()) == (False,) * 4
    assert notifier._sock is None  # not even a socket was opened
    assert _received(sock) == []


def test_an_abstract_namespace_socket_is_reached_through_the_at_sign():
    name = f"chase-test-{uuid.uuid4().hex}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind("\0" + name)
    try:
        with Notifier({"NOTIFY_SOCKET": "@" + name}) as notifier:
            assert notifier.ready()
        assert _received(sock) == ["READY=1"]
    finally:
        sock.close()


def test_status_is_sent_only_when_it_changes(systemd):
    path, sock = systemd
    with Notifier({"NOTIFY_SOCKET": path}) as notifier:
        sent = [notifier.status(s) for s in ("chasing", "chasing", "coasting", "coasting", "chasing")]
    assert sent == [True, False, True, False, True]
    assert _received(sock) == ["STATUS=chasing", "STATUS=coasting", "STATUS=chasing"]


def test_a_newline_in_a_status_cannot_inject_another_assignment(systemd):
    path, sock = systemd
    with Notifier({"NOTIFY_SOCKET": path}) as notifier:
        notifier.status("bad\nREADY=1")
    assert _received(sock) == ["STATUS=bad READY=1"]


def test_watchdog_pings_are_paced_to_a_quarter_of_the_interval_on_the_given_clock(systemd):
    path, sock = systemd
    with Notifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "2000000"}) as notifier:
        sent = [notifier.watchdog(now_s=i * 0.02) for i in range(101)]  # 2 s of a 50 Hz loop
    assert [i for i, s in enumerate(sent) if s] == [0, 25, 50, 75, 100]
    assert _received(sock) == ["WATCHDOG=1"] * 5


@pytest.mark.parametrize(
    "env",
    [
        {},  # systemd asked for no watchdog
        {"WATCHDOG_USEC": "0"},
        {"WATCHDOG_USEC": "soon"},
        {"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "1"},  # meant for another process
    ],
)
def test_no_watchdog_is_sent_unless_systemd_asked_this_process_for_one(systemd, env):
    path, sock = systemd
    with Notifier({"NOTIFY_SOCKET": path, **env}, pid=4242) as notifier:
        assert not notifier.watchdog_enabled
        assert not notifier.watchdog()
    assert _received(sock) == []


def test_watchdog_pid_equal_to_ours_enables_the_watchdog(systemd):
    path, sock = systemd
    with Notifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "500000", "WATCHDOG_PID": "4242"}, pid=4242) as n:
        assert n.watchdog_interval_s == 0.5
        assert n.watchdog()
    assert _received(sock) == ["WATCHDOG=1"]


def test_a_missing_socket_is_logged_once_and_never_raised(caplog):
    with tempfile.TemporaryDirectory(prefix="chase-notify-") as tmp:
        notifier = Notifier({"NOTIFY_SOCKET": os.path.join(tmp, "nobody-listens.sock")})
        with caplog.at_level(logging.WARNING, logger="companion"):
            results = [notifier.ready(), notifier.status("a"), notifier.stopping()]
        notifier.close()
    assert results == [False, False, False]
    assert sum("sd_notify" in r.getMessage() for r in caplog.records) == 1


def test_a_relative_notify_socket_is_ignored_with_a_warning(caplog):
    with caplog.at_level(logging.WARNING, logger="companion"):
        notifier = Notifier({"NOTIFY_SOCKET": "relative.sock"})
    assert not notifier.enabled
    assert not notifier.ready()
    assert any("NOTIFY_SOCKET" in r.getMessage() for r in caplog.records)


def test_reading_the_process_environment_by_default(systemd, monkeypatch):
    path, sock = systemd
    monkeypatch.setenv("NOTIFY_SOCKET", path)
    monkeypatch.delenv("WATCHDOG_USEC", raising=False)
    with Notifier() as notifier:
        notifier.ready()
    assert _received(sock) == ["READY=1"]


def _unit_settings() -> dict[str, list[str]]:
    path = Path(__file__).resolve().parents[2] / "docs" / "chase.service"
    settings: dict[str, list[str]] = {}
    for line in path.read_text().splitlines():
        line = line.strip()
        if line and not line.startswith(("#", "[")):
            key, _, value = line.partition("=")
            settings.setdefault(key, []).append(value)
    return settings


def test_the_service_unit_asks_for_the_notifications_this_module_sends():
    unit = _unit_settings()
    assert unit["Type"] == ["notify"] and unit["NotifyAccess"] == ["main"]
    assert unit["WatchdogSec"] == ["2"]  # WATCHDOG_USEC=2000000: pinged every 0.5 s at most
    assert unit["Restart"] == ["on-failure"] and unit["RestartPreventExitStatus"] == ["2"]
    assert unit["User"] == ["chase"]
    assert unit["ExecStart"] == ["chase run --config /etc/chase/chase.yaml"]
    # the notify socket is AF_UNIX: a hardening line that dropped it would silence READY
    assert "AF_UNIX" in unit["RestrictAddressFamilies"][0].split()


def test_a_socket_nobody_reads_never_blocks_the_caller(systemd):
    # The service's loop calls the notifier every cycle: when systemd (or a test's fake) stops
    # reading, the kernel queue fills and a blocking send would freeze the loop. It must drop.
    import signal

    path, _ = systemd

    class Blocked(BaseException):  # not an OSError: the notifier must not swallow it
        pass

    def hung(*_):
        raise Blocked("notifier send blocked")

    old = signal.signal(signal.SIGALRM, hung)
    signal.alarm(10)
    try:
        with Notifier({"NOTIFY_SOCKET": path}) as notifier:
            results = [notifier.status(f"state {i}") for i in range(5000)]
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    assert results[0] is True and results[-1] is False  # the queue filled: later ones dropped
