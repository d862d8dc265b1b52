"""What a stop does in every state, measured (issue 8; docs/RELIABILITY.md "Stopping in every state").

Part 1 (lock-step, seconds): the companion's `App` against link.fake_autopilot on a simulated
clock; for each state a stop request, then `App.stop()`: the phase found, what was done, the
simulated time from the request to the end of `stop()`, and where the vehicle ended.

Part 2 (``--e2e``, real time, ~1 min): `chase run --auto` against `chase mock` as processes;
SIGTERM during the take-off climb (px4 + land, ardupilot + hold) and mid-chase (px4 + land):
wall time from the signal to the exit, the line printed, and the mock's end state read with
`chase status --json` straight from the vehicle.

    PYTHONPATH=$PWD python benchmarks/stop_outcomes.py [--e2e]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "unit"))


def lockstep() -> None:
    from test_app_stop import FAST_LADDER, _climbing, airborne, chasing, make_app

    S = __import__("companion.mission", fromlist=["MissionState"]).MissionState

    def rung(state):
        def go(app, clock, ap, car):
            chasing(app)
            car.silent_after_s = car.next_t
            app.run(until=lambda: app.mission.state is state, duration_s=3.0)
        return go

    def landing(app, clock, ap, car):
        airborne(app)
        app.land()
        app.run(duration_s=0.5)

    def returning(app, clock, ap, car):
        airborne(app)
        app.return_to_launch()
        app.run(duration_s=0.2)

    def failsafe(app, clock, ap, car):
        chasing(app)
        ap.operator_set_mode("POSCTL")
        app.run(duration_s=0.2)

    cases = [
        ("idle", lambda app, clock, ap, car: setattr(ap, "heard", False), "land"),
        ("connected", lambda app, clock, ap, car: app.connect(5.0), "land"),
        ("armed", lambda app, clock, ap, car: (app.connect(5.0), app.arm()), "land"),
        ("taking_off", lambda app, clock, ap, car: _climbing(app, ap, clock), "land"),
        ("taking_off", lambda app, clock, ap, car: _climbing(app, ap, clock), "hold"),
        ("taking_off", lambda app, clock, ap, car: _climbing(app, ap, clock), "handback"),
        ("airborne", lambda app, clock, ap, car: airborne(app), "land"),
        ("chasing", lambda app, clock, ap, car: chasing(app), "land"),
        ("chasing", lambda app, clock, ap, car: chasing(app), "hold"),
        ("chasing", lambda app, clock, ap, car: chasing(app), "handback"),
        ("coasting", rung(S.COASTING), "land"),
        ("holding", rung(S.HOLDING), "land"),
        ("climbing", rung(S.CLIMBING), "land"),
        ("landing", landing, "hold"),
        ("returning", returning, "land"),
        ("failsafe", failsafe, "land"),
    ]
    print("| state | on_sigterm | stop found | done | request -> stop() returned (sim s) | vehicle after |")
    print("|---|---|---|---|---|---|")
    for name, setup, on_sigterm in cases:
        app, clock, ap, car = make_app(on_sigterm=on_sigterm, mission=FAST_LADDER)
        setup(app, clock, ap, car)
        t = clock.now()
        app.request_stop()
        app.run(duration_s=1.0)
        out = app.stop()
        ap.poll()
        where = f"{'armed' if ap.armed else 'disarmed'}, {ap.mode}, z {ap.p[2]:.2f} m"
        print(f"| {name} | {on_sigterm} | {out.phase} | {out.done} | {clock.now() - t:.2f} | {where} |")


def e2e() -> None:
    from support import ChaseProcess, free_udp_port

    py = sys.executable
    rows = []
    for autopilot, action, when in (("px4", "land", "climb"), ("ardupilot", "hold", "climb"), ("px4", "land", "chase")):
        port = free_udp_port()
        with tempfile.TemporaryDirectory(prefix="chase-stop-") as d:
            env = dict(os.environ, PYTHONUNBUFFERED="1")
            sock = Path(d) / "ctl.sock"
            svc = ChaseProcess(["run", "--connect", f"udpin:127.0.0.1:{port}", "--auto", "--alt", "5", "--timeout", "30",
                                "--set", f"log.runs_dir={d}/runs", "--set", f"service.control_socket={sock}",
                                "--set", f"service.on_sigterm={action}"], env)
            mock = None
            try:
                svc.wait_line("connecting", 60.0)
                mock = ChaseProcess(["mock", "--autopilot", autopilot, "--vehicle", f"udpout:127.0.0.1:{port}",
                                     "--heartbeat-hz", "2", "--ready-after", "0.5"], env)
                mock.wait_line("up:", 30.0)
                if when == "chase":
                    svc.wait_line("chasing", 60.0)
                    time.sleep(2.0)
                else:
                    from companion.control import ControlClient, ControlError

                    while True:
                        try:
                            st = ControlClient(str(sock)).request({"cmd": "status"}, 2.0).get("result") or {}
                        except ControlError:
                            st = {}
                        if st.get("mission") == "armed" and (st.get("height_above_home_m") or 0) > 0.5:
                            break
                        time.sleep(0.05)
                t0 = time.monotonic()
                svc.proc.send_signal(signal.SIGTERM)
                rc = svc.proc.wait(timeout=120)
                took = time.monotonic() - t0
                line = svc.wait_line("stopped in", 5.0)
                res = subprocess.run([py, "-m", "companion.cli", "status", "--json", "--connect",
                                      f"udpin:127.0.0.1:{port}", "--socket", f"{d}/none.sock"],
                                     capture_output=True, text=True, timeout=30)
                end = json.loads(res.stdout)
            finally:
                svc.kill()
                if mock is not None:
                    mock.stop()
        rows.append((autopilot, action, when, rc, took, line.split("chase run: ")[-1], end))
    print("| autopilot | on_sigterm | SIGTERM during | exit | SIGTERM -> exit (s) | printed | mock after |")
    print("|---|---|---|---|---|---|---|")
    for autopilot, action, when, rc, took, line, end in rows:
        after = (f"{'armed' if end['armed'] else 'disarmed'}, {end['mode']}, {end['landed_state']}, "
                 f"vz {end['velocity_enu_m_s'][2]:+.2f} m/s" if end.get("velocity_enu_m_s") else str(end))
        print(f"| {autopilot} | {action} | {when} | {rc} | {took:.1f} | {line} | {after} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--e2e", action="store_true", help="also run chase run against chase mock (real time)")
    args = parser.parse_args()
    lockstep()
    if args.e2e:
        e2e()


if __name__ == "__main__":
    main()
