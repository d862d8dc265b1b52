"""Setpoint rate at the autopilot while strangers flood the companion's udpin port (issue 8).

Three processes on loopback, in real time: sitl_mock's PX4 (hovering, counting every
SET_POSITION_TARGET_LOCAL_NED it receives), a flooder, and the companion's link
(`MavlinkAutopilot` over ``udpin``) streaming setpoints at ``--rate`` Hz from a RealClock loop
that also polls the link, as the chase loop does. Phase 1 has no flood; in phase 2 the flooder
sends HEARTBEATs from ``--ports`` distinct source ports (then keeps going from fresh ports at
``--flood-hz``). Printed: setpoints per second received by the autopilot in each phase.

Run: ``python benchmarks/link_flood.py`` (defaults: 10 000 ports, 50 Hz, 10 s per phase).
The companion side imports `link` from PYTHONPATH, so the same script measures another
checkout (e.g. the code before issue 8) by pointing PYTHONPATH there.
"""

from __future__ import annotations

import argparse
import logging
import multiprocessing as mp
import socket
import sys
import time
from pathlib import Path

sys.path.append(str(Path(__file__).resolve().parents[1]))  # PYTHONPATH wins: measure any checkout


def _free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def _mock(port: int, duration_s: float, out: mp.Queue) -> None:
    from sitl_mock.realtime import run_realtime
    from sitl_mock.scenarios import make_scenario
    from sitl_mock.world import MockWorld

    world = MockWorld(autopilot="px4", scenario=make_scenario("circle", seed=1), seed=1,
                      vehicle_endpoint=f"udpout:127.0.0.1:{port}", start_airborne=True)
    arrivals: list[float] = []
    handle = world.autopilot.handle

    def counting(msg, t):
        if msg.name == "SET_POSITION_TARGET_LOCAL_NED":
            arrivals.append(time.monotonic())
        return handle(msg, t)

    world.autopilot.handle = counting
    try:
        run_realtime(world, duration_s=duration_s)
    finally:
        world.close()
        out.put(arrivals)


def _flood(port: int, ports: int, flood_hz: float, start_at: float, stop_at: float, count) -> None:
    from pymavlink.dialects.v20 import common

    mav = common.MAVLink(None, srcSystem=77, srcComponent=1)
    hb = bytes(mav.heartbeat_encode(6, 8, 0, 0, 4).pack(mav))
    while time.monotonic() < start_at:
        time.sleep(0.01)
    sent = 0
    t0 = time.monotonic()
    while time.monotonic() < stop_at:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))  # a fresh source port for every datagram
        s.sendto(hb, ("127.0.0.1", port))
        s.close()
        sent += 1
        count.value = sent
        if sent >= ports:  # the first `ports` as fast as possible, then at flood_hz
            ahead = (sent - ports) / flood_hz - (time.monotonic() - t0)
            if ahead > 0:
                time.sleep(ahead)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ports", type=int, default=10_000)
    p.add_argument("--flood-hz", type=float, default=1000.0, help="datagrams/s after the first --ports")
    p.add_argument("--rate", type=float, default=50.0, help="setpoint rate, Hz")
    p.add_argument("--phase-s", type=float, default=10.0)
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)

    import numpy as np

    from companion.clock import RealClock
    from link.config import LinkConfig
    from link.mavlink_autopilot import MavlinkAutopilot
    from link.ports import LinkError, SetpointEnu

    port = _free_port()
    settle_s = 8.0
    total_s = settle_s + 2 * args.phase_s + 2.0
    results: mp.Queue = mp.Queue()
    mock = mp.Process(target=_mock, args=(port, total_s, results), daemon=True)
    clock = RealClock()
    ap = MavlinkAutopilot(LinkConfig(connect=f"udpin:127.0.0.1:{port}"), clock)
    mock.start()
    ap.wait_ready(timeout_s=20.0)
    ap.start_offboard()
    t_phase1 = time.monotonic() + 1.0
    t_phase2 = t_phase1 + args.phase_s
    t_end = t_phase2 + args.phase_s
    flooded = mp.Value("l", 0)
    flood = mp.Process(target=_flood, args=(port, args.ports, args.flood_hz, t_phase2, t_end, flooded), daemon=True)
    flood.start()
    target = np.array([0.0, 0.0, 2.0])
    period = 1.0 / args.rate
    next_t = time.monotonic()
    sent = [0, 0]
    cpu = [time.process_time(), 0.0, 0.0]
    lost = ""
    while time.monotonic() < t_end:
        ap.poll()
        try:
            ap.send_setpoint(SetpointEnu(0.0, position_m=target, velocity_m_s=np.zeros(3)))
        except LinkError as exc:  # the autopilot left offboard: setpoints came too slowly
            if not lost:
                lost = f"; offboard lost {time.monotonic() - t_phase2:+.1f} s after the flood began ({exc})"
        phase = time.monotonic() >= t_phase2
        if phase and not cpu[1]:
            cpu[1] = time.process_time()
        sent[phase] += 1
        next_t += period
        time.sleep(max(0.0, next_t - time.monotonic()))
    cpu[2] = time.process_time()
    flood.join(timeout=5.0)
    stats = getattr(ap.conn, "stats", None)  # absent before issue 8
    seen = f", {stats.peers_seen} sender addresses counted" if stats is not None else ""
    ap.close()
    arrivals = results.get(timeout=total_s + 30.0)
    mock.join(timeout=5.0)
    a = np.asarray(arrivals)
    r1 = np.count_nonzero((a >= t_phase1) & (a < t_phase2)) / args.phase_s
    r2 = np.count_nonzero((a >= t_phase2) & (a < t_end)) / args.phase_s
    print(f"link_flood: setpoints sent at {sent[0] / (args.phase_s + 1.0):.1f} Hz, then {sent[1] / args.phase_s:.1f} Hz "
          f"(target {args.rate:g}); received by the autopilot: "
          f"{r1:.1f} Hz without flood, {r2:.1f} Hz while {args.ports} source ports flood udpin "
          f"(then {args.flood_hz:g} datagrams/s from fresh ports; {flooded.value} flood datagrams sent{seen}){lost}; "
          f"companion CPU {(cpu[1] - cpu[0]) / (args.phase_s + 1.0):.0%} "
          f"then {(cpu[2] - cpu[1]) / args.phase_s:.0%} of a core")
    return 0


if __name__ == "__main__":
    sys.exit(main())
