"""Control socket under load (issue 8): 200 concurrent operators, and `land` while idle clients fill the table.

The real `ControlServer` on a unix socket, polled the way `chase run` polls it (once per loop
cycle, ``--rate`` Hz, default 50), with a fake App whose actions return at once. Real
`ControlClient`s in threads, real time (this is a measurement; the unit tests use a simulated
clock and assert no timings).

1. ``--clients`` (200) clients send ``status`` at the same moment: how many get an answer,
   the slowest answer, and the longest single ``poll`` (time taken from the flight loop).
2. ``--trials`` (50) times: an attacker keeps 3 x MAX_CONNECTIONS idle connections open (each
   sent half a request; refilled before every trial), then one ``land`` (odd trials: ``hold``)
   is timed from connect to answer.

Run:  PYTHONPATH=$PWD .venv/bin/python benchmarks/control_load.py
"""

from __future__ import annotations

import argparse
import os
import shutil
import socket
import statistics
import sys
import tempfile
import threading
import time

from companion.control import MAX_CONNECTIONS, ControlClient, ControlError, ControlServer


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


class Loop:
    """Polls the server at ``rate_hz`` in a thread, like the service's loop; records each poll's duration."""

    def __init__(self, server: ControlServer, app: App, rate_hz: float) -> None:
        self.server, self.app, self.period_s = server, app, 1.0 / rate_hz
        self.poll_s: list[float] = []  # wall time of each poll
        self.poll_cpu_s: list[float] = []  # CPU time of each poll (the machine's load does not count)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            t0, c0 = time.perf_counter(), time.thread_time()
            self.server.poll(self.app)
            self.poll_s.append(time.perf_counter() - t0)
            self.poll_cpu_s.append(time.thread_time() - c0)

    def close(self) -> None:
        self._stop.set()
        self._thread.join()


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
        time.sleep(0.05)  # let the loop accept them: the table is full before land arrives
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
    app = App()
    try:
        with ControlServer(path, request_timeout_s=10.0) as server:  # idle clients stay for the whole trial
            loop = Loop(server, app, args.rate)
            try:
                answered, lat, errors = concurrent_clients(path, args.clients)
                print(f"{args.clients} concurrent clients: {answered} answered, {len(errors)} failed; "
                      f"answer latency median {_ms(lat, 0.5):.0f} ms, max {_ms(lat, 1.0):.0f} ms; "
                      f"longest poll {1e3 * max(loop.poll_s):.1f} ms wall, {1e3 * max(loop.poll_cpu_s):.1f} ms CPU "
                      f"(server polled at {args.rate:g} Hz)")
                for e in errors[:3]:
                    print(f"  e.g. {e}")
                loop.poll_s.clear()
                loop.poll_cpu_s.clear()
                evicted0 = server.rejections["evicted"]
                lat2, failures = land_with_full_table(path, args.trials)
                print(f"land/hold with {3 * MAX_CONNECTIONS} idle clients on a table of {MAX_CONNECTIONS}: "
                      f"{len(lat2)}/{args.trials} answered, {failures} failed; latency median {_ms(lat2, 0.5):.1f} ms, "
                      f"p95 {_ms(lat2, 0.95):.1f} ms, max {_ms(lat2, 1.0):.1f} ms; "
                      f"{server.rejections['evicted'] - evicted0} idle clients evicted; "
                      f"longest poll {1e3 * max(loop.poll_s):.1f} ms wall, {1e3 * max(loop.poll_cpu_s):.1f} ms CPU")
            finally:
                loop.close()
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    return 0 if answered == args.clients and failures == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
