"""TIMESYNC's latency and offset against the mock with a known one-way delay, in lock-step (issue 9).

The mock's link gets a latency fault of ``d`` each way on an otherwise ideal link (the stiff
world), the pymavlink adapter reads it once per loop cycle as the companion does, and
`link.timesync` must find ``d`` despite the wait for the next read, which half the round trip
counts (0 to one loop period: the "~10 ms high" of issue 9). The mock's clock is the SimClock's
(its ``time_boot`` starts at 0 with ours), so the true offset is 0 and the true one-way delay is
``d`` plus the mock's stepping (at most one 1 ms clock tick).
Tolerance: 2 ms, two of the mock's millisecond ``time_boot_ms`` stamps. The real-time
counterpart is a benchmark (benchmarks/timesync_latency.py).
"""

import numpy as np
import pytest

from companion.clock import SimClock
from link.config import LinkConfig
from link.connection import MavlinkConnection
from link.mavlink_autopilot import MavlinkAutopilot
from sitl_mock.faults import Fault
from sitl_mock.scenarios import make_scenario
from sitl_mock.world import MockWorld

from support import free_udp_port

TOL_S = 0.002


def _estimate(one_way_s: float, loop_s: float, jitter_s: float, duration_s: float = 12.0):
    port = free_udp_port()
    clock = SimClock(tick_s=0.001)
    config = LinkConfig(connect=f"udpin:127.0.0.1:{port}")
    conn = MavlinkConnection(config.connect, clock, sysid=1, compid=config.own_compid)
    world = MockWorld(autopilot="ardupilot", scenario=make_scenario("circle", seed=0), seed=0,
                      vehicle_endpoint=f"udpout:127.0.0.1:{port}", world="stiff")
    if one_way_s > 0.0:
        world.schedule(Fault("latency", 0.0, 10.0 * duration_s, "both", one_way_s))
    clock.add_ticker(world.step_to)
    ap = MavlinkAutopilot(config, clock, connection=conn)
    rng = np.random.default_rng(7)
    try:
        while clock.now() < duration_s:
            clock.sleep(loop_s + (rng.uniform(0.0, jitter_s) if jitter_s > 0.0 else 0.0))
            ap.poll()
        ts = ap.timesync
        return ts.latency_s, ts.offset_s, 0.5 * ts.rtt_s, ts.n_samples
    finally:
        ap.close()
        world.close()


@pytest.mark.parametrize("one_way_s", [0.0, 0.03])
@pytest.mark.parametrize("loop_s, jitter_s", [(0.04, 0.0), (0.02, 0.01)], ids=["25Hz", "50Hz-jitter"])
def test_timesync_finds_the_mocks_one_way_delay_and_offset_despite_the_loops_read_wait(one_way_s, loop_s, jitter_s):
    latency, offset, half_rtt, n = _estimate(one_way_s, loop_s, jitter_s)
    assert n >= 8
    assert latency == pytest.approx(one_way_s + 0.0005, abs=TOL_S)
    assert offset == pytest.approx(0.0, abs=TOL_S)
    # Half the round trip, as read, still carries the read wait: what the estimate no longer uses.
    assert half_rtt > latency + 0.004
