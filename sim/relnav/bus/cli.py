"""The command line: ``python -m relnav.bus router | replay`` (``docs/distributed.md``).

``replay`` reads the same log format as ``relnav replay`` (``docs/data-format.md``, "Replay
logs") and the filter settings from a scenario, and sends the poses to an estimator; the
estimates at the log's rows equal those of ``relnav replay`` on the same log
(``tests/test_replay_bus.py``)."""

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
from relnav.bus.session import Router
from relnav.track import FilterTrack


def load_run_file(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a file written by ``python -m relnav.bus replay``: ``{"status": ..., "t_s": array,
    "<filter>_<field>": array}`` (one row per log row)."""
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
    """A replay log (``docs/data-format.md``, the format ``relnav replay`` reads) through an
    estimator on the bus, with the filter settings of a scenario; writes the estimates."""
    import dataclasses as dc

    from relnav.replay import LogError, read_log
    from relnav.runs import FilterInputs, run_filters_bus
    from relnav.scenario import load_scenario, scenario_from_dict

    if args.poses or args.setup:
        raise BusError("--poses/--setup (.npz poses and a JSON setup) are no longer read: give the poses as a CSV or "
                       "Parquet log (docs/data-format.md, 'Replay logs') and the filter settings as a scenario TOML: "
                       "python -m relnav.bus replay LOG --config SCENARIO.toml ...")
    if not args.log:
        raise BusError("give the log to replay: python -m relnav.bus replay LOG [--config SCENARIO.toml] ...")
    overrides = _parse_set(args.set)
    sc = load_scenario(args.config, overrides) if args.config else scenario_from_dict({}, source="<defaults>",
                                                                                        overrides=overrides)
    if sc.filter.init == "truth":
        raise LogError("replay has no truth to start from: use filter.init = 'measurement'")
    log = read_log(args.log, sc.thrusters.geometry.wrench_matrix())
    fi = _log_inputs(sc, log, FilterInputs)
    if log.cov is not None:  # the log's own covariances say their attitude axes
        frame = "observer" if log.attitude_cov_frame == "observer" else "measured_body"
        sc = dc.replace(sc, camera=dc.replace(sc.camera, covariance_frame=frame))
    with Bus(connect=args.connect, mode=args.mode, prefix=args.prefix, config_file=args.zenoh_config,
             on_estimator_loss=args.on_estimator_loss, recovery_timeout_s=args.recovery_timeout) as bus:
        bus.wait_for_estimator(timeout_s=args.timeout)
        tracks, status = run_filters_bus(sc, fi, bus, args.target, pace=args.pace, window=args.window, speed=args.speed,
                                         timeout_s=args.timeout, shutdown=args.shutdown)
    _save_tracks(Path(args.out), log.t_s, tracks, status)
    st = status
    print(f"{args.target}: {int(log.valid.sum())} poses sent, {st['received']} received, {st['rejected']} rejected, "
          f"{st['lost']} lost, {st['missing']} missing; {st['unanswered']} unanswered")
    return 0


def _log_inputs(sc: Any, log: Any, inputs_type: Any) -> Any:
    """The filters' inputs of a replay log, as ``relnav replay`` gives them."""
    from relnav.replay import measurement_covariances

    n = len(log.t_s)
    z = np.zeros((n, 3))
    r = np.where(log.valid[:, None], log.r_m, 0.0)
    q = np.where(log.valid[:, None], log.q, np.array([1.0, 0.0, 0.0, 0.0]))
    return inputs_type(log.t_s, r, q, measurement_covariances(sc, log), log.valid,
                       z if log.force_body_n is None else log.force_body_n,
                       z if log.torque_body_nm is None else log.torque_body_nm)


def _parse_set(items: list[str] | None) -> dict[str, str]:
    out = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise BusError(f"--set {item!r}: expected KEY=VALUE")
        out[key.strip()] = value.strip()
    return out


def _save_tracks(path: Path, t_s: np.ndarray, tracks: dict[str, FilterTrack], status: dict[str, Any]) -> None:
    """The estimates at every log row (NaN where the log has no pose), as
    :func:`load_run_file` reads them: ``t_s``, ``<filter>_<field>``, ``status``."""
    arrays: dict[str, np.ndarray] = {"t_s": t_s}
    for f, tr in tracks.items():
        for fld in dataclasses.fields(FilterTrack):
            value = getattr(tr, fld.name)
            if value is not None:
                arrays[f"{f}_{fld.name}"] = value
    arrays["status_json"] = np.array(json.dumps(status))
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, allow_pickle=False, **arrays)
    os.replace(tmp, path)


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
    q.add_argument("log", nargs="?", help="CSV or Parquet replay log (docs/data-format.md), as relnav replay reads")
    q.add_argument("--config", help="scenario TOML: the filter, body and camera settings (default: built-in)")
    q.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key")
    q.add_argument("--poses", help=argparse.SUPPRESS)  # the old .npz input: refused with a pointer
    q.add_argument("--setup", help=argparse.SUPPRESS)
    q.add_argument("--out", required=True, help=".npz to write the estimates to (one row per log row)")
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
    except (BusError, ValueError, OSError) as e:  # LogError and ConfigError are ValueErrors
        print(f"relnav.bus: error: {e}", file=sys.stderr)
        return 2
