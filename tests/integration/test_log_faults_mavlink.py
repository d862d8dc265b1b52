"""A real file-size limit mid-chase (issue 8 "a full disk kills the flight"), through MAVLink.

The whole companion flies the mock in lock-step (`companion.mavlink_sim.run_mavlink`) in a
subprocess whose RLIMIT_FSIZE is lowered as the chase starts (SIGXFSZ ignored, so the kernel
answers EFBIG "File too large" like ENOSPC on a full disk): flight.tlog and cycles.csv fail for
real in the middle of the chase. The chase must go on, the stop must land, and the folder must
end with a valid summary.json that names the error.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

SCRIPT = textwrap.dedent(
    """
    import json, resource, signal, sys
    from pathlib import Path

    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # else the kernel kills the process at the limit

    from companion.config import ChaseConfig
    from companion.mavlink_sim import MavlinkSimOptions, run_mavlink
    from companion.run_summary import SummaryWriter, app_providers
    from sitl_mock.scenarios import make_scenario

    out = Path(sys.argv[1])
    info = {}

    def before(app, world):
        info["writer"] = SummaryWriter(app.runlog, app_providers(app), app.clock.now)
        app.loop.on_cycle.append(info["writer"].tick)

    def during(app, world):
        t = app.clock.now() - app.chase_started_s
        if "limit" not in info:
            # The chase has begun: every file may grow by ~12 kB more, so the tlog (the biggest)
            # fails ~0.5 s into the chase and cycles.csv later.
            app.runlog.flush()
            limit = max(p.stat().st_size for p in out.iterdir()) + 12000
            resource.setrlimit(resource.RLIMIT_FSIZE, (limit, resource.getrlimit(resource.RLIMIT_FSIZE)[1]))
            info["limit"] = limit
        if app.runlog.first_error and "t_error_s" not in info:
            info["t_error_s"] = t
            info["sent_at_error"] = app.loop.stats.setpoints_sent
        if t >= 3.0 and not app.stop_requested:
            info["status"] = app.status()
            info["sent_at_stop"] = app.loop.stats.setpoints_sent
            info["mission_at_stop"] = app.mission.state.value
            app.request_stop()  # as SIGTERM: service.on_sigterm = land
        return False

    run = run_mavlink(ChaseConfig(), make_scenario("circle", seed=0), MavlinkSimOptions(duration_s=30.0),
                      out_dir=out, before_chase=before, during_chase=during)
    writer = info.pop("writer")
    writer.write(final=True)
    info.update(final_state=run.final_state, late_cycles=run.stats.late_cycles,
                stats=writer.runlog.stats().__dict__)
    print(json.dumps(info))
    """
)


def test_the_chase_survives_a_real_write_limit_and_the_stop_lands(tmp_path):
    out = tmp_path / "20261213T120000Z"
    res = subprocess.run([sys.executable, "-c", SCRIPT, str(out)], capture_output=True, text=True, timeout=300,
                         cwd=ROOT)
    assert res.returncode == 0, res.stderr[-3000:]
    info = json.loads(res.stdout.strip().splitlines()[-1])
    st = info["stats"]
    # The tlog failed for real, mid-chase, and said so once in the journal (each file at most once).
    assert st["tlog_stopped"] == "error"
    assert st["log_error"] == st["tlog_error"] and "flight.tlog: File too large" in st["log_error"]  # the first
    if st["cycles_stopped"]:  # cycles.csv reaches the limit later, during the landing (~8.5 s of 9)
        assert st["cycles_stopped"] == "error" and "cycles.csv: File too large" in st["cycles_error"]
    assert 0.0 < info["t_error_s"] < 3.0
    assert res.stderr.count("tlog recording stopped") == 1 and res.stderr.count("run log: write") <= 1
    # The chase went on: ~20 Hz of setpoints from the error to the stop, still chasing.
    assert info["mission_at_stop"] == "chasing"
    assert info["sent_at_stop"] - info["sent_at_error"] >= 19 * (3.0 - info["t_error_s"])
    assert info["status"]["logging"].startswith("stopped:") and "File too large" in info["status"]["log_error"]
    # The stop landed and disarmed (PX4 mock: back to "connected").
    assert info["final_state"] == "connected"
    # Nothing on disk beyond the limit; summary.json is valid JSON naming the error.
    assert all(p.stat().st_size <= info["limit"] for p in out.iterdir())
    summary = json.loads((out / "summary.json").read_text(), parse_constant=lambda c: (_ for _ in ()).throw(ValueError(c)))
    assert summary["final"] is True and "File too large" in summary["logs"]["log_error"]
    assert summary["loop"]["setpoints_sent"] >= info["sent_at_stop"] and summary["run"]["mission"] == "connected"
    assert {"codec", "decoder_dropped", "ignored_sources"} <= set(summary["link"])
