"""`chase soak`: a long lock-step session against the mock with random faults from the matrix."""

from __future__ import annotations

import argparse
import logging
import math

from companion.commands.conventions import positive_number, positive_seconds
from companion.errors import UsageError

_log = logging.getLogger("companion")


def register(sub) -> None:
    p = sub.add_parser(
        "soak",
        help="fly a long simulated session with random faults (lock-step), check the setpoint audit",
        description="Fly the companion against sitl_mock in lock-step simulated time for --minutes, with a "
        "random fault from the fault matrix (docs/RELIABILITY.md) every --fault-interval seconds on "
        "average, and an operator who re-engages, lands after a failsafe and swaps a low battery. Prints "
        "progress each simulated minute and a final table: faults by kind, setpoint gaps, RSS, crashes, "
        "audit violations. Exit 1 on any crash, audit violation or setpoint gap over --max-gap.",
    )
    p.add_argument("--minutes", type=positive_number, default=10.0, metavar="MIN",
                   help="simulated minutes, at most 1440 (default 10)")
    p.add_argument("--seed", type=int, default=0, help="seeds the faults, the car and the mock (default 0)")
    p.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4",
                   help="the mock's flavour: px4 | ardupilot (default px4)")
    p.add_argument("--fault-interval", type=positive_seconds, default=20.0, metavar="S",
                   help="mean simulated seconds between faults (default 20)")
    p.add_argument("--max-gap", type=positive_seconds, default=None, metavar="S",
                   help="longest setpoint gap allowed while streaming (default 0.5 s: half PX4's COM_OF_LOSS_T)")
    p.add_argument("--all-faults", action="store_true",
                   help="also draw the faults today's code is known to fail (companion.soak.KNOWN_BROKEN)")
    p.add_argument("--matrix", action="store_true",
                   help="instead: fly every case of the fault matrix once and print its measured outcome (markdown)")
    p.add_argument("--out", default=None, metavar="DIR", help="run folder for cycles.csv and flight.tlog (default none)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if not (math.isfinite(args.minutes) and 0.0 < args.minutes <= 24 * 60):
        raise UsageError(f"--minutes must be in (0, 1440], got {args.minutes}")
    if not (math.isfinite(args.fault_interval) and args.fault_interval >= 1.0):
        raise UsageError(f"--fault-interval must be >= 1 s, got {args.fault_interval}")
    from companion import soak

    if args.matrix:
        return _matrix(soak, args.seed)
    gap_bound = soak.GAP_BOUND_S if args.max_gap is None else args.max_gap
    if not (math.isfinite(gap_bound) and gap_bound > 0.0):
        raise UsageError(f"--max-gap must be positive, got {args.max_gap}")

    def progress(t_s: float, info: dict) -> None:
        faults = sum(info["faults"].values())
        print(f"  t = {t_s / 60.0:6.1f} min  {info['state']:<10} faults {faults:4d}  sorties {info['sorties']:3d}  "
              f"setpoints {info['setpoints']:7d}  violations {info['violations']:3d}  gap max "
              f"{1e3 * info['gap_max_s']:4.0f} ms  RSS {info['rss_b'] / 2**20:7.1f} MB", flush=True)

    print(f"soak: {args.minutes:g} simulated min, seed {args.seed}, {args.autopilot}, a fault every "
          f"~{args.fault_interval:g} s", flush=True)
    r = soak.soak(args.minutes, seed=args.seed, autopilot=args.autopilot, mean_interval_s=args.fault_interval,
                  out_dir=args.out, all_faults=args.all_faults, progress=progress)
    print(format_report(r, gap_bound))
    return 1 if r.violations(gap_bound) else 0


def _matrix(soak, seed: int) -> int:
    """Fly each matrix case (lock-step, seeded) and print its row; exit 1 if any crashed."""
    import tempfile
    from pathlib import Path

    print("| case | outcome | states from the fault on | failsafe after | recovery | max error | max setpoint speed "
          "| cycles.csv |")
    print("|---|---|---|---|---|---|---|---|")
    crashed = False
    with tempfile.TemporaryDirectory(prefix="chase-matrix-") as tmp:
        for case in soak.MATRIX:
            r = soak.fly_case(case, out_dir=Path(tmp) / case.name, seed=seed)
            fig = soak.case_figures(r)
            crashed = crashed or fig["crashed"] is not None
            print(soak.format_case_row(fig), flush=True)
    return 1 if crashed else 0


def format_report(r, gap_bound_s: float) -> str:
    """The final table of a `companion.soak.SoakReport`."""
    mb = 2 ** 20
    a = r.audit
    lines = [
        f"soak {r.minutes:g} min (seed {r.seed}) in {r.wall_s:.0f} s wall "
        f"({60.0 * r.minutes / max(r.wall_s, 1e-9):.1f}x real time)",
        f"  {'faults injected':<28} {sum(r.faults.values())}",
    ]
    lines += [f"    {k:<26} {n}" for k, n in sorted(r.faults.items())]
    lines += [
        f"  {'sorties (take-offs)':<28} {r.sorties}",
        f"  {'chasing':<28} {r.chase_s / 60.0:.1f} min",
        f"  {'operator retries':<28} {r.operator_retries}",
        f"  {'setpoints audited':<28} {a.setpoints}",
        f"  {'setpoint gap p99 / max':<28} {1e3 * a.gap_p99_s:.0f} / {1e3 * a.gap_max_s:.0f} ms "
        f"(bound {1e3 * gap_bound_s:.0f} ms)",
        f"  {'RSS start / end / growth':<28} {r.rss_start_b / mb:.1f} / {r.rss_end_b / mb:.1f} / {r.rss_growth_b / mb:+.2f} MB",
        f"  {'crashes':<28} {len(r.crashes)}",
        f"  {'audit violations':<28} {sum(a.violations.values())}",
    ]
    lines += [f"    {k:<26} {n}" for k, n in sorted(a.violations.items())]
    lines += [f"    e.g. t = {v.t_s:.2f} s {v.reason}: {v.detail}" for v in a.examples[:5]]
    lines += [f"    {c}" for c in r.crashes]
    bad = r.violations(gap_bound_s)
    lines.append("result: " + ("FAIL (" + "; ".join(bad) + ")" if bad else "ok"))
    return "\n".join(lines)
