"""Control socket under load (issue 8): 200 concurrent operators, and `land` while idle clients fill the table.

The real `ControlServer` on a unix socket, in its own process, polled the way `chase run` polls
it (once per loop cycle, ``--rate`` Hz, default 50), with a fake App whose actions return at
once. Real `ControlClient`s in threads of this process, real time (this is a measurement; the
unit tests use a simulated clock and assert no timings). "poll CPU" is the CPU time one poll
takes from the flight loop's cycle.

1. ``--clients`` (200) clients send ``status`` at the same moment: how many get an answer,
   the slowest answer, and the longest single ``poll`` (time taken from the flight loop).
2. ``--trials`` (50) times: an attacker keeps 3 x MAX_CONNECTIONS idle connections open (each
   sent half a request; refilled before every trial), then one ``land`` (odd trials: ``hold``)
   is timed from connect to answer.

Run:  PYTHONPATH=$PWD .venv/bin/python benchmarks/control_load.py
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import shutil
import socket
import sys
import tempfile
import threading
import time

from companion.control import ACCEPT_PER_POLL, MAX_CONNECTIONS, ControlClient, ControlError, ControlServer


class App:
    def __init__(self) -> None:
        self.calls = []

    def _act(self, name):
        self.calls.append(name)

    def arm(self):
        self._act("arm")

    def disarm(self):
        self._act("disarm")

    def takeoff(self, alt_m):
        self._act("takeoff")

    def land(self):
        self._act("land")

    def hold(self):
        self._act("hold")

    def start_chase(self):
        self._act("chase")

    def status(self):
        return {"mission": "chasing", "mode": "OFFBOARD", "armed": True, "position_enu_m": [1.0, 2.0, 3.0],
                "target_age_s": 0.04, "plan_status": "optimal", "cycles": 12345}


def _serve(path: str, rate_hz: float, stop, ready, results) -> None:
    """The service side, in its own process (the clients' threads do not share its GIL): poll at
    ``rate_hz`` like the flight loop until ``stop``; then send the polls' durations and the counters."""
    app = App()
    period_s = 1.0 / rate_hz
    wall: list[float] = []
    cpu: list[float] = []
    with ControlServer(path, request_timeout_s=10.0) as server:  # idle clients stay for a whole trial
        ready.set()
        next_s = time.perf_counter()
        while not stop.is_set():
            next_s += period_s
            time.sleep(max(0.0, next_s - time.perf_counter()))
            t0, c0 = time.perf_counter(), time.process_time()
            server.poll(app)
            wall.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        results.put({"wall": wall, "cpu": cpu, "rejections": dict(server.rejections), "served": server.served})


class Service:
    """`_serve` in a child process for the duration of a ``with`` block; ``stats`` afterwards."""

    def __init__(self, path: str, rate_hz: float) -> None:
        ctx = multiprocessing.get_context("fork")
        self._stop, self._ready, self._results = ctx.Event(), ctx.Event(), ctx.Queue()
        self._proc = ctx.Process(target=_serve, args=(path, rate_hz, self._stop, self._ready, self._results))
        self.stats: dict = {}

    def __enter__(self) -> "Service":
        self._proc.start()
        if not self._ready.wait(30.0):
            raise RuntimeError("the server process did not start")
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self.stats = self._results.get(timeout=30.0)
        self._proc.join(timeout=10.0)


def concurrent_clients(path: str, n: int) -> tuple[int, list[float], list[str]]:
    """``n`` clients at once; (answered, latencies in s, errors)."""
    barrier = threading.Barrier(n)
    lat: list[float] = []
    errors: list[str] = []
    lock = threading.Lock()

    def client() -> None:
        barrier.wait()
        t0 = time.perf_counter()
        try:
            ans = ControlClient(path).request({"cmd": "status"}, 10.0)
            ok = ans["ok"]
        except ControlError as exc:
            with lock:
                errors.append(str(exc))
            return
        with lock:
            if ok:
                lat.append(time.perf_counter() - t0)
            else:
                errors.append(str(ans))

    threads = [threading.Thread(target=client) for _ in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return len(lat), lat, errors


def land_with_full_table(path: str, trials: int) -> tuple[list[float], int]:
    """(latencies of the answered land/hold requests in s, failures)."""
    idle: list[socket.socket] = []
    lat: list[float] = []
    failures = 0
    for i in range(trials):
        for s in idle:
            s.close()
        idle = []
        for _ in range(3 * MAX_CONNECTIONS):
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            s.connect(path)
            s.sendall(b'{"cmd"')
            idle.append(s)
        time.sleep(0.2)  # let the loop accept them (10 polls): the table is full before land arrives
        t0 = time.perf_counter()
        try:
            ans = ControlClient(path).request({"cmd": "land" if i % 2 == 0 else "hold"}, 5.0)
        except ControlError:
            failures += 1
            continue
        if ans["ok"]:
            lat.append(time.perf_counter() - t0)
        else:
            failures += 1
    for s in idle:
        s.close()
    return lat, failures


def _ms(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return 1e3 * xs[min(len(xs) - 1, int(q * len(xs)))] if xs else float("nan")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clients", type=int, default=200, help="concurrent clients (default 200)")
    ap.add_argument("--trials", type=int, default=50, help="land/hold trials with a full table (default 50)")
    ap.add_argument("--rate", type=float, default=50.0, metavar="HZ", help="server polls per second (default 50)")
    args = ap.parse_args(argv)
    folder = tempfile.mkdtemp(prefix="cl", dir="/tmp")
    path = os.path.join(folder, "c.sock")
    try:
        with Service(path, args.rate) as svc:
            answered, lat, errors = concurrent_clients(path, args.clients)
        st = svc.stats
        print(f"{args.clients} concurrent clients: {answered} answered, {len(errors)} failed; "
              f"answer latency median {_ms(lat, 0.5):.0f} ms, max {_ms(lat, 1.0):.0f} ms; "
              f"poll CPU p99 {_ms(st['cpu'], 0.99):.1f} ms, max {_ms(st['cpu'], 1.0):.1f} ms "
              f"(ACCEPT_PER_POLL {ACCEPT_PER_POLL}, polled at {args.rate:g} Hz)")
        for e in errors[:3]:
            print(f"  e.g. {e}")
        with Service(path, args.rate) as svc:
            lat2, failures = land_with_full_table(path, args.trials)
        st = svc.stats
        print(f"land/hold with {3 * MAX_CONNECTIONS} idle clients on a table of {MAX_CONNECTIONS}: "
              f"{len(lat2)}/{args.trials} answered, {failures} failed; latency median {_ms(lat2, 0.5):.1f} ms, "
              f"p95 {_ms(lat2, 0.95):.1f} ms, max {_ms(lat2, 1.0):.1f} ms; "
              f"{st['rejections'].get('evicted', 0)} idle clients evicted; "
              f"poll CPU p99 {_ms(st['cpu'], 0.99):.1f} ms, max {_ms(st['cpu'], 1.0):.1f} ms")
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    return 0 if answered == args.clients and failures == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
