"""TIMESYNC's latency estimate against the mock in real time, with a known one-way delay (issue 9).

The mock runs on the wall clock in a child process (`sitl_mock.realtime`, as ``chase mock`` runs
it) with a ``latency`` fault of ``--delay`` seconds each way on top of its world's link (stock: 3 ms
+- 1 ms; stiff: ideal); this process reads the link once per ``--loop`` seconds on a `RealClock`,
as the companion's loop does, for ``--duration`` seconds. Prints link.timesync's latency and offset
and, for comparison, half the median round trip as read (the estimate before issue 9, which counts
the wait for the next read). The mock's true one-way delay is the world's link + the fault + its
stepping (run_realtime wakes at most every 5 ms, and on every datagram). The lock-step test is
tests/integration/test_timesync_latency.py.

    PYTHONPATH=$PWD python benchmarks/timesync_latency.py [--delay 0.02] [--world stock] [--loop 0.04] [--duration 20]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import sys
import time
from pathlib import Path

sys.path.append(str(Path(__file__).resolve().parents[1]))  # PYTHONPATH wins: measure any checkout


def _mock(port: int, delay_s: float, world_name: str, duration_s: float) -> None:
    from sitl_mock.faults import Fault
    from sitl_mock.realtime import run_realtime
    from sitl_mock.scenarios import make_scenario
    from sitl_mock.world import MockWorld

    world = MockWorld(autopilot="ardupilot", scenario=make_scenario("circle", seed=0), seed=0,
                      vehicle_endpoint=f"udpout:127.0.0.1:{port}", world=world_name)
    if delay_s > 0.0:
        world.schedule(Fault("latency", 0.0, 10.0 * duration_s, "both", delay_s))
    try:
        run_realtime(world, duration_s=duration_s)
    finally:
        world.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--delay", type=float, default=0.02, help="one-way latency fault, s")
    ap.add_argument("--world", default="stock")
    ap.add_argument("--loop", type=float, default=0.04, help="read period, s (the companion's cycle)")
    ap.add_argument("--duration", type=float, default=20.0)
    args = ap.parse_args()

    from companion.clock import RealClock
    from companion.mavlink_sim import free_udp_port
    from link.config import LinkConfig
    from link.connection import MavlinkConnection
    from link.mavlink_autopilot import MavlinkAutopilot
    import numpy as np

    port = free_udp_port()
    clock = RealClock()
    config = LinkConfig(connect=f"udpin:127.0.0.1:{port}")
    conn = MavlinkConnection(config.connect, clock, sysid=1, compid=config.own_compid)
    child = mp.get_context("spawn").Process(target=_mock, args=(port, args.delay, args.world, args.duration + 5.0))
    child.start()
    adapter = MavlinkAutopilot(config, clock, connection=conn)
    try:
        end = clock.now() + args.duration
        while clock.now() < end:
            clock.sleep(args.loop)
            adapter.poll()
        ts = adapter.timesync
        world_link = {"stock": 0.003, "stiff": 0.0}.get(args.world, float("nan"))
        print(f"world {args.world}, fault {1e3 * args.delay:.1f} ms each way (+ world link {1e3 * world_link:g} ms), "
              f"reads every {1e3 * args.loop:.0f} ms, {ts.n_samples} TIMESYNC answers:")
        print(f"  latency {1e3 * ts.latency_s:.2f} ms (true {1e3 * (args.delay + world_link):.1f} ms + the mock's "
              f"stepping), half the median round trip as read {1e3 * 0.5 * ts.rtt_s:.2f} ms, "
              f"offset {1e3 * ts.offset_s:.2f} ms")
        legs = ts._legs()
        ups = [x.up_s for x in ts._samples]
        b = min(x[1] for x in ts._stamps) if ts._stamps else float("nan")
        print(f"  legs: a = tc1 - t0 from {1e3 * min(ups):.2f} to {1e3 * max(ups):.2f} "
              f"(median {1e3 * float(np.median(ups)):.2f}), "
              f"min b {1e3 * b:.2f}, "
              f"min rtt as read {1e3 * min(x.rtt_s for x in ts._samples):.2f} ms; {'used' if legs else 'inconsistent: fallback'}")
    finally:
        adapter.close()
        child.join(timeout=args.duration + 10.0)
        if child.is_alive():
            child.terminate()


if __name__ == "__main__":
    t0 = time.monotonic()
    main()
