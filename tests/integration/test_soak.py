"""`chase soak`, short: one simulated minute of random matrix faults (issue 8, "Soak").

No crash, the mock's setpoint audit clean and no setpoint gap over the bound while the
companion meant to stream. RSS is reported by the command, not asserted here (a two-minute
run says nothing about leaks; the hour-long figure is in docs/RELIABILITY.md).
"""

from __future__ import annotations

from companion.commands.soak import format_report
from companion.soak import GAP_BOUND_S, soak


def test_a_simulated_minute_of_random_faults_keeps_the_setpoints_inside_the_audit():
    r = soak(1.0, seed=1, mean_interval_s=5.0)
    print(format_report(r, GAP_BOUND_S))
    assert r.crashes == []
    assert sum(r.faults.values()) >= 3  # faults really happened
    assert r.sorties >= 1 and r.chase_s > 25.0  # and the companion really chased between them
    assert r.audit.setpoints > 50 * 25  # >= 50 Hz while chasing
    assert r.violations(GAP_BOUND_S) == [], r.violations(GAP_BOUND_S)
