"""Fuzz the control socket: random and mutated requests through the real `ControlServer` (issue 8).

Every request goes over a real unix socket to the real server (`companion.control`), which runs
the real request parser and `handle_request` against a fake App (the vehicle is not needed: the
app's actions only record what reached them). A simulated clock drives the deadlines, so idle
clients time out without waiting.

Run:  PYTHONPATH=$PWD .venv/bin/python benchmarks/fuzz_control.py --requests 100000 --seed 0

Prints the answers by rejection reason and the failures; exit 1 on any failure. A failure is:
an exception out of ``poll``, an ``internal_error`` answer (the fake app raises only typed
errors, so an internal error is a bug in the server), a client left without an answer or a
close (a hang), an answer that is not one protocol message, the server's counters disagreeing
with the answers, or an app action with an argument the protocol should have refused.
tests/unit/test_fuzz_control.py runs the same fuzzer, seeded, for 1 200 requests.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import shutil
import socket
import sys
import tempfile
import time
from collections import Counter
from dataclasses import dataclass, field

from companion.control import (
    COMMANDS,
    MAX_REQUEST_BYTES,
    REJECT_REASONS,
    TAKEOFF_ALT_RANGE_M,
    ControlServer,
)
from link.ports import CommandDenied, NotReady

BATCH = 32  # connections in flight at once
TIMEOUT_S = 1.0  # the server's request_timeout_s (simulated)
MAX_POLLS = 400  # per batch; a client still unresolved after that is a hang


class FuzzApp:
    """Records every action that reaches it; refuses some with the typed errors the real app raises."""

    def __init__(self, rng: random.Random) -> None:
        self.rng = rng
        self.calls: list[tuple] = []
        self.armed = False

    def _act(self, *call) -> None:
        self.calls.append(call)
        roll = self.rng.random()
        if roll < 0.1:
            raise NotReady(f"cannot {call[0]} now")
        if roll < 0.15:
            raise CommandDenied(400, 4, "denied")

    def arm(self):
        self._act("arm")
        self.armed = True

    def disarm(self):
        self._act("disarm")
        self.armed = False

    def takeoff(self, alt_m):
        self._act("takeoff", alt_m)

    def land(self):
        self._act("land")

    def hold(self):
        self._act("hold")

    def start_chase(self):
        self._act("chase")

    def land_on_car(self):
        self._act("land-on-car")

    def set_offset(self, frame, vector):
        self._act("offset", frame, vector)

    def status(self) -> dict:
        return {"mission": "chasing", "mode": "OFFBOARD", "armed": self.armed, "position_enu_m": [1.0, math.nan, 2.0]}


# ------------------------------------------------------------------------------------ inputs
_VALID = [
    {"cmd": c} for c in COMMANDS if c not in ("takeoff", "offset")
] + [{"cmd": "takeoff", "alt_m": a} for a in (0.5, 2.0, 10, 499.9)] + [
    {"cmd": "offset", "behind_m": 5.0, "left_m": 0.0, "up_m": 3.0},
    {"cmd": "offset", "frame": "local", "north_m": -4.0, "east_m": 0.0, "up_m": 2.0}]

_ODD_VALUES = [None, True, False, 0, -1, 1e308, -1e308, 1e-320, 2**64, "", "arm", "x" * 300, [], {}, [1, [2, [3]]],
               {"cmd": "land"}, "\u0000", "\ud800", "\u202e", 0.49, 500.01]
_ODD_TEXT = [b"NaN", b"Infinity", b"-Infinity", b"1e999", b"-0", b'"\\ud800"', b'"\\u0000"', b"null", b"true",
             b"[" * 5 + b"]" * 5, b"{" * 3, b'"' + b"\\" * 9, b"9" * 5000]


@dataclass(frozen=True)
class Case:
    """One client: its bytes and how it behaves (``send`` then newline-terminated or not, ``half``:
    shut its sending side after, ``close``: go away without reading, ``idle``: send and wait)."""

    payload: bytes
    how: str = "send"


def _valid(rng: random.Random) -> bytes:
    req = dict(rng.choice(_VALID))
    text = json.dumps(req, separators=rng.choice([(",", ":"), (", ", ": ")]))
    return text.encode()


def _mutate(rng: random.Random, data: bytes) -> bytes:
    buf = bytearray(data)
    for _ in range(rng.randint(1, 6)):
        op = rng.randrange(8)
        pos = rng.randint(0, len(buf))
        if op == 0 and buf:  # flip a bit
            i = rng.randrange(len(buf))
            buf[i] ^= 1 << rng.randrange(8)
        elif op == 1:  # insert random bytes
            buf[pos:pos] = rng.randbytes(rng.randint(1, 8))
        elif op == 2 and buf:  # delete a span
            del buf[pos:pos + rng.randint(1, 8)]
        elif op == 3:  # insert an odd JSON token
            buf[pos:pos] = rng.choice(_ODD_TEXT)
        elif op == 4:  # duplicate a span
            span = bytes(buf[pos:pos + rng.randint(1, 16)])
            buf[pos:pos] = span * rng.randint(1, 50)
        elif op == 5:  # truncate
            del buf[pos:]
        elif op == 6:  # wrap in nesting
            n = rng.choice([1, 3, 5, 50, 2000, 30000])
            buf[:] = b"[" * n + buf + b"]" * n
        else:  # an extra or odd field
            try:
                obj = json.loads(bytes(buf))
            except (ValueError, RecursionError):
                obj = None
            if isinstance(obj, dict):
                key = rng.choice(["cmd", "alt_m", "force", "", "x" * 50, "\u00e9"])
                obj[key] = rng.choice(_ODD_VALUES)
                try:
                    buf[:] = json.dumps(obj).encode("utf-8", "surrogatepass")
                except (TypeError, ValueError):
                    pass
    return bytes(buf)


def _random_bytes(rng: random.Random) -> bytes:
    n = rng.choice([0, 1, 2, 10, 100, 1000, MAX_REQUEST_BYTES, MAX_REQUEST_BYTES + 1, 20000, 70000])
    alphabet = rng.choice([None, b'{}[]":,\\ 0123456789aeflnrstu\n', b"[", b"\xff\xfe\x80\xc0"])
    if alphabet is None:
        return rng.randbytes(n)
    return bytes(rng.choices(alphabet, k=min(n, 5000))) + (b"x" * max(0, n - 5000))


def make_case(rng: random.Random) -> Case:
    """One random client: a valid, mutated, random or structured-hostile request, and a behaviour."""
    kind = rng.random()
    if kind < 0.15:
        payload = _valid(rng)
    elif kind < 0.75:
        payload = _mutate(rng, _valid(rng))
    elif kind < 0.9:
        payload = _random_bytes(rng)
    else:
        payload = json.dumps({"cmd": rng.choice(COMMANDS), "alt_m": rng.choice(_ODD_VALUES)}).encode()
    how = rng.choices(["send", "half", "close", "idle"], weights=[80, 8, 6, 6])[0]
    if how == "send" and rng.random() < 0.95:
        payload += b"\n"
    return Case(payload, how)


# ------------------------------------------------------------------------------------ driver
@dataclass
class Report:
    requests: int = 0
    answers: Counter = field(default_factory=Counter)  # "ok" or the rejection reason, as the clients read them
    server: Counter = field(default_factory=Counter)  # the server's own rejection counters
    failures: Counter = field(default_factory=Counter)
    examples: dict = field(default_factory=dict)  # one failing payload per failure kind
    wall_s: float = 0.0

    @property
    def crashes(self) -> int:
        return sum(self.failures.values())


class _Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _fail(report: Report, kind: str, case: Case | None) -> None:
    report.failures[kind] += 1
    if case is not None:
        report.examples.setdefault(kind, case.payload[:200])


def _batch(server: ControlServer, app: FuzzApp, clock: _Clock, cases: list[Case], report: Report, path: str) -> None:
    clients = []
    for case in cases:
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.connect(path)
        s.setblocking(False)
        try:
            view = memoryview(case.payload)
            while view:  # the server drains between sends when a payload exceeds the socket buffer
                try:
                    view = view[s.send(view):]
                except BlockingIOError:
                    _poll(server, app, report, case)
        except OSError:
            pass  # the server refused it mid-send (too long) and closed: its answer is still readable
        if case.how == "half":
            s.shutdown(socket.SHUT_WR)
        if case.how == "close":
            s.close()
            continue
        clients.append([s, case, bytearray(), False])
    polls = 0
    advanced = False
    while any(not done for *_, done in clients) and polls < MAX_POLLS:
        polls += 1
        waiting = [case.how for _s, case, _b, done in clients if not done]
        if not advanced and (polls >= MAX_POLLS // 2 or all(how == "idle" for how in waiting)):
            clock.t += 2 * TIMEOUT_S + 0.1  # idle clients: past the read and the write deadline
            advanced = True
        _poll(server, app, report, None)
        for c in clients:
            s, case, buf, done = c
            if done:
                continue
            try:
                chunk = s.recv(65536)
            except BlockingIOError:
                continue
            except OSError:
                chunk = b""
            if chunk:
                buf += chunk
                if b"\n" not in buf:
                    continue
            c[3] = True
            _check_answer(bytes(buf), case, report)
    for s, case, _buf, done in clients:
        if not done:
            _fail(report, "hang", case)
        s.close()
    clock.t += 2 * TIMEOUT_S + 0.1
    _poll(server, app, report, None)  # whatever is left times out


def _poll(server: ControlServer, app: FuzzApp, report: Report, case: Case | None) -> None:
    try:
        server.poll(app)
    except Exception as exc:  # noqa: BLE001 - this is what the fuzzer looks for
        _fail(report, f"poll raised {type(exc).__name__}", case)


def _check_answer(data: bytes, case: Case, report: Report) -> None:
    line = data.partition(b"\n")[0]
    if not line:
        report.answers["closed without answer"] += 1  # allowed only when it never sent a request
        if case.payload.strip() and case.how != "idle":
            _fail(report, "closed without an answer", case)
        return
    try:
        answer = json.loads(line)
    except ValueError:
        _fail(report, "answer not JSON", case)
        return
    if not isinstance(answer, dict) or not isinstance(answer.get("ok"), bool):
        _fail(report, "answer without ok", case)
        return
    if answer["ok"]:
        report.answers["ok"] += 1
        return
    reason = answer.get("reason")
    if reason not in REJECT_REASONS or answer.get("exit_code") not in (1, 2) or "\n" in str(answer.get("error")):
        _fail(report, "malformed error answer", case)
    report.answers[reason] += 1
    if reason == "internal_error":
        _fail(report, "internal_error", case)


def run(requests: int, seed: int) -> Report:
    """Fuzz a fresh server with ``requests`` clients from ``random.Random(seed)``; the `Report`."""
    rng = random.Random(seed)
    report = Report()
    folder = tempfile.mkdtemp(prefix="fz", dir="/tmp")
    path = os.path.join(folder, "c.sock")
    clock = _Clock()
    app = FuzzApp(random.Random(seed + 1))
    t0 = time.perf_counter()
    try:
        with ControlServer(path, request_timeout_s=TIMEOUT_S, now_s=clock) as server:
            done = 0
            while done < requests:
                n = min(BATCH, requests - done)
                _batch(server, app, clock, [make_case(rng) for _ in range(n)], report, path)
                done += n
            report.requests = done
            report.server = Counter(server.rejections)
            # Still serving after all that.
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            s.connect(path)
            s.sendall(b'{"cmd": "ping"}\n')
            for _ in range(10):
                server.poll(app)
            s.settimeout(5.0)
            if json.loads(s.makefile("rb").readline()) != {"ok": True, "result": "pong"}:
                _fail(report, "no pong at the end", None)
            s.close()
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    report.wall_s = time.perf_counter() - t0
    # Counters agree with what the clients read (the server also counts rejections no client saw:
    # incomplete, reset, timeouts of clients that had gone).
    for reason, n in report.answers.items():
        if reason in REJECT_REASONS and report.server[reason] < n:
            _fail(report, f"server counted fewer {reason} than answered", None)
    lo, hi = TAKEOFF_ALT_RANGE_M
    for call in app.calls:
        if call[0] == "takeoff" and not (isinstance(call[1], float) and lo <= call[1] <= hi):
            _fail(report, "takeoff with an altitude the protocol must refuse", None)
    return report


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--requests", type=int, default=100_000, metavar="N", help="clients to fuzz with (default 100000)")
    ap.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    args = ap.parse_args(argv)
    if args.requests < 1:
        ap.error("--requests must be >= 1")
    report = run(args.requests, args.seed)
    print(f"fuzz_control: {report.requests} requests, seed {args.seed}, {report.wall_s:.1f} s wall")
    print("answers read by clients:")
    for reason, n in sorted(report.answers.items(), key=lambda kv: -kv[1]):
        print(f"  {reason:<24} {n}")
    print("server rejections by reason:")
    for reason in REJECT_REASONS:
        if report.server[reason]:
            print(f"  {reason:<24} {report.server[reason]}")
    print(f"failures: {report.crashes}")
    for kind, n in report.failures.items():
        print(f"  {kind}: {n} (e.g. {report.examples.get(kind, b'')!r})")
    return 1 if report.crashes else 0


if __name__ == "__main__":
    sys.exit(main())
