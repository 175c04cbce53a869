"""The command line: ``python -m relnav.bus router | replay`` (``docs/distributed.md``)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import signal
import sys
import threading
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from relnav.bus.client import Bus
from relnav.bus.common import PREFIX, BusError
from relnav.bus.data import BusRun, FilterSetup, PoseStream
from relnav.bus.session import Router
from relnav.track import FilterTrack


def _save_run(path: Path, run: BusRun) -> None:
    arrays: dict[str, np.ndarray] = {"sent_ns": run.sent_ns}
    for f, tr in run.tracks.items():
        for field in dataclasses.fields(FilterTrack):
            value = getattr(tr, field.name)
            if value is not None:
                arrays[f"{f}_{field.name}"] = value
    arrays["status_json"] = np.array(json.dumps(run.status))
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, allow_pickle=False, **arrays)
    os.replace(tmp, path)


def load_run_file(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a file written by ``python -m relnav.bus replay``: ``{"status": ..., "<filter>_<field>": array}``."""
    with np.load(path) as z:
        out: dict[str, Any] = {k: z[k] for k in z.files if k != "status_json"}
        out["status"] = json.loads(str(z["status_json"]))
    return out


def _cmd_router(args: argparse.Namespace) -> int:
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    with Router(args.listen, scouting=args.scouting, config_file=args.zenoh_config):
        print(f"relnav router listening on {', '.join(args.listen)}", flush=True)
        stop.wait()
    return 0


def _cmd_replay(args: argparse.Namespace) -> int:
    """Publish poses from an .npz file (t_s, r_m, q, cov, optional force_body_n,
    torque_body_nm) with the configuration in a JSON file; write the estimates."""
    with np.load(args.poses) as z:
        get = lambda k: z[k] if k in z.files else None  # noqa: E731
        stream = PoseStream(z["t_s"], z["r_m"], z["q"], z["cov"], get("force_body_n"), get("torque_body_nm"), get("t_pub_s"))
    cfg = json.loads(Path(args.setup).read_text())
    for k in ("inertia_kg_m2", "force_psd_n2_s", "torque_psd_n2m2_s", "x0", "p0"):
        cfg[k] = np.asarray(cfg[k], dtype=float)
    if "filters" in cfg:
        cfg["filters"] = tuple(cfg["filters"])
    setup = FilterSetup(**cfg)
    with Bus(connect=args.connect, mode=args.mode, prefix=args.prefix, config_file=args.zenoh_config,
             on_estimator_loss=args.on_estimator_loss, recovery_timeout_s=args.recovery_timeout) as bus:
        bus.wait_for_estimator(timeout_s=args.timeout)
        run = bus.run(args.target, stream, setup, pace=args.pace, window=args.window, speed=args.speed, timeout_s=args.timeout, shutdown=args.shutdown)
    _save_run(Path(args.out), run)
    st = run.status
    print(f"{args.target}: {run.sent} poses sent, {st['received']} received, {st['rejected']} rejected, {st['lost']} lost, "
          f"{st['missing']} missing; {st['unanswered']} unanswered, {len(run.gaps)} gaps")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m relnav.bus", description="relnav Zenoh bus helpers")
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("router", help="run a Zenoh router (the hub of a distributed run) until SIGINT/SIGTERM")
    r.add_argument("--listen", action="append", required=True, metavar="ENDPOINT", help="e.g. tcp/0.0.0.0:7447")
    r.add_argument("--scouting", action="store_true", help="turn on multicast/gossip scouting")
    r.add_argument("--zenoh-config", help="Zenoh JSON5 config file to start from")
    r.set_defaults(func=_cmd_router)
    q = sub.add_parser("replay", help="publish a run's poses to an estimator and save its estimates")
    q.add_argument("--connect", action="append", required=True, metavar="ENDPOINT")
    q.add_argument("--mode", default="client", choices=("peer", "client"))
    q.add_argument("--prefix", default=PREFIX)
    q.add_argument("--zenoh-config")
    q.add_argument("--target", default="target0")
    q.add_argument("--poses", required=True, help=".npz with t_s, r_m, q, cov[, force_body_n, torque_body_nm, t_pub_s]")
    q.add_argument("--setup", required=True, help="JSON with the FilterSetup fields")
    q.add_argument("--out", required=True, help=".npz to write the estimates to")
    q.add_argument("--pace", default="flow", choices=("flow", "realtime"))
    q.add_argument("--window", type=int, default=16)
    q.add_argument("--speed", type=float, default=1.0)
    q.add_argument("--timeout", type=float, default=30.0)
    q.add_argument("--shutdown", action="store_true", help="ask the estimator to exit at the end")
    q.add_argument("--on-estimator-loss", default="fail", choices=("fail", "wait"),
                   help="if the estimator's liveliness token goes mid-run: fail, or wait for it (or a replacement)")
    q.add_argument("--recovery-timeout", type=float, default=30.0, help="longest wait (s) for the estimator to come back")
    q.set_defaults(func=_cmd_replay)
    args = p.parse_args(argv)
    try:
        return int(args.func(args))
    except (BusError, ValueError, OSError) as e:
        print(f"relnav.bus: error: {e}", file=sys.stderr)
        return 2
