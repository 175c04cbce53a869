"""The command line: ``python -m relnav.bus router | replay`` (``docs/distributed.md``).

``replay LOG --out DIR`` reads the log format of ``relnav replay`` (``docs/data-format.md``,
"Replay logs") with the filter settings of a scenario (``--config``, ``--set``), sends the
poses to an estimator on the bus and writes what ``relnav replay`` writes, plus
``bus.npz`` (:mod:`relnav.replay_bus`). A bad log, scenario or output directory is one
line on stderr and status 2, as for ``relnav``; Ctrl-C (SIGINT) is status 130 and SIGTERM
143; whatever stops the replay, ``DIR`` keeps what it had (nothing half-written).

Nothing in :mod:`relnav.bus` imports this module (only ``python -m relnav.bus`` does), so
its replay may use :mod:`relnav.runs`, which imports :mod:`relnav.bus`: the dependency
points one way.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path
from typing import Sequence

from relnav.bus.client import Bus
from relnav.bus.common import PREFIX, BusError
from relnav.bus.session import Router
from relnav.cli import hours_arg, parse_set, run_command, seconds_arg
from relnav.preflight import DEFAULT_TIME_LIMIT_H

#: What the old ``--poses``/``--setup`` input gets.
OLD_INPUT = ("--poses/--setup (.npz poses and a JSON setup) are no longer read: give the poses as a CSV or Parquet "
             "log (docs/data-format.md, 'Replay logs') and the filter settings as a scenario TOML: "
             "python -m relnav.bus replay LOG --config SCENARIO.toml --connect ENDPOINT --out DIR")


def _user_errors() -> tuple[type[BaseException], ...]:
    """One line and status 2: the bus's errors, a bad log, scenario or output directory
    (``LogError``, ``ConfigError``, ``OutputError`` are ValueErrors), an OSError, and
    ``relnav.runs.RunError`` if the replay got that far."""
    types: list[type[BaseException]] = [BusError, ValueError, OSError]
    runs = sys.modules.get("relnav.runs")
    if runs is not None:
        types.append(runs.RunError)
    return tuple(types)


def _cmd_router(args: argparse.Namespace) -> int:
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    with Router(args.listen, scouting=args.scouting, config_file=args.zenoh_config):
        print(f"relnav router listening on {', '.join(args.listen)}", flush=True)
        stop.wait()
    return 0


def _cmd_replay(args: argparse.Namespace) -> int:
    """A replay log through an estimator on the bus, into ``--out`` (module doc)."""
    from relnav.preflight import preflight_replay
    from relnav.replay import LogError, scan_log
    from relnav.replay_bus import replay_over_bus
    from relnav.results import output_dir
    from relnav.scenario import load_scenario, scenario_from_dict

    if args.poses or args.setup:
        raise BusError(OLD_INPUT)
    if not args.log:
        raise BusError("give the log to replay: python -m relnav.bus replay LOG --connect ENDPOINT --out DIR "
                       "(docs/data-format.md, 'Replay logs')")
    if Path(args.out).suffix == ".npz":
        raise BusError(f"--out {args.out}: give a directory (it gets run.parquet, summary.json and bus.npz, "
                       "docs/data-format.md), not an .npz file")
    overrides = parse_set(args.set)
    sc = load_scenario(args.config, overrides) if args.config else scenario_from_dict({}, source="<defaults>",
                                                                                        overrides=overrides)
    if sc.filter.init == "truth":
        raise LogError("replay has no truth to start from: use filter.init = 'measurement'")
    log_path = Path(args.log)
    if not log_path.exists():
        raise LogError(f"{log_path}: no such log file")
    command = "python -m relnav.bus " + " ".join(sys.argv[1:])
    options = dict(pace=args.pace, window=args.window, speed=args.speed, timeout_s=args.timeout, shutdown=args.shutdown)
    with output_dir(Path(args.out), "replay", force=args.force, command=command) as st:
        spool = st.path / ".log.relnav-tmp-spool"
        try:
            info = scan_log(log_path, spool, sc.thrusters.geometry.wrench_matrix())
            pf = preflight_replay(sc, info, figures=not args.no_figures, time_limit_h=args.time_limit_h)
            for w in pf.warnings:
                print(f"relnav.bus: warning: {w}", file=sys.stderr)
            with Bus(connect=args.connect, mode=args.mode, prefix=args.prefix, config_file=args.zenoh_config,
                     on_estimator_loss=args.on_estimator_loss, recovery_timeout_s=args.recovery_timeout) as bus:
                bus.wait_for_estimator(timeout_s=args.timeout)
                res, run = replay_over_bus(sc, info, st.path, bus, args.target, figures=not args.no_figures,
                                           command=command, run_options=options)
        finally:
            spool.unlink(missing_ok=True)
    s = run.status
    print(f"{args.target}: {run.sent} poses sent ({info.valid}/{info.rows} log rows), {s['received']} received, "
          f"{s['rejected']} rejected, {s['lost']} lost, {s['missing']} missing; {s['unanswered']} unanswered, "
          f"{len(run.gaps)} gaps")
    for h in res.health:
        print(f"  {h.line()}")
    for w in res.summary.get("warnings", []):
        print(f"relnav.bus: warning: {w}", file=sys.stderr)
    print(f"wrote run.parquet, summary.json, bus.npz{'' if args.no_figures else ' and figures'} in {args.out}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m relnav.bus", description="relnav Zenoh bus helpers")
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("router", help="run a Zenoh router (the hub of a distributed run) until SIGINT/SIGTERM")
    r.add_argument("--listen", action="append", required=True, metavar="ENDPOINT", help="e.g. tcp/0.0.0.0:7447")
    r.add_argument("--scouting", action="store_true", help="turn on multicast/gossip scouting")
    r.add_argument("--zenoh-config", help="Zenoh JSON5 config file to start from")
    r.set_defaults(func=_cmd_router)
    q = sub.add_parser("replay", help="a replay log (docs/data-format.md) through an estimator on the bus; writes DIR")
    q.add_argument("log", nargs="?", help="CSV or Parquet log, the format relnav replay reads (docs/data-format.md)")
    q.add_argument("--config", help="scenario TOML: the filter, body and camera settings (default: built-in)")
    q.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key")
    q.add_argument("--out", required=True, help="directory for run.parquet, summary.json, figures and bus.npz")
    q.add_argument("--force", action="store_true", help="replace the results of an earlier replay in --out")
    q.add_argument("--no-figures", action="store_true", help="skip the figures")
    q.add_argument("--time-limit-h", type=hours_arg, default=DEFAULT_TIME_LIMIT_H, metavar="HOURS",
                   help=f"refuse a replay estimated to take longer (default {DEFAULT_TIME_LIMIT_H:g}; 0: no limit)")
    q.add_argument("--poses", help=argparse.SUPPRESS)  # the old .npz input: refused with a pointer
    q.add_argument("--setup", help=argparse.SUPPRESS)
    q.add_argument("--connect", action="append", required=True, metavar="ENDPOINT")
    q.add_argument("--mode", default="client", choices=("peer", "client"))
    q.add_argument("--prefix", default=PREFIX)
    q.add_argument("--zenoh-config")
    q.add_argument("--target", default="target0")
    q.add_argument("--pace", default="flow", choices=("flow", "realtime"))
    q.add_argument("--window", type=int, default=16)
    q.add_argument("--speed", type=float, default=1.0)
    q.add_argument("--timeout", type=seconds_arg, default=30.0)
    q.add_argument("--shutdown", action="store_true", help="ask the estimator to exit at the end")
    q.add_argument("--on-estimator-loss", default="fail", choices=("fail", "wait"),
                   help="if the estimator's liveliness token goes mid-run: fail, or wait for it (or a replacement)")
    q.add_argument("--recovery-timeout", type=seconds_arg, default=30.0, help="longest wait (s) for the estimator to come back")
    q.set_defaults(func=_cmd_replay)
    args = p.parse_args(argv)
    return run_command("relnav.bus", lambda: args.func(args), _user_errors, catch_sigterm=args.command == "replay")
