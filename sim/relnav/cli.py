"""The ``relnav`` command.

Every subcommand reports a bad scenario, log or argument as one line on stderr and exits
with status 2, without a traceback and without leaving partial output behind.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Sequence

import numpy as np

from relnav.metrics import STATE_NAMES
from relnav.replay import LogError
from relnav.report import ReportError
from relnav.results import atomic_output_dir
from relnav.runs import RunError
from relnav.scenario import ConfigError, load_scenario


def parse_set(items: Sequence[str] | None) -> dict[str, str]:
    """``["camera.rate_hz=30", ...]`` → ``{"camera.rate_hz": "30"}``."""
    out: dict[str, str] = {}
    for item in items or ():
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE, e.g. --set camera.rate_hz=30")
        out[key.strip()] = value.strip()
    return out


def cmd_propagate(args: argparse.Namespace) -> int:
    """Propagate the scenario's initial state torque-free with the Rust propagator."""
    import relnav

    sc = load_scenario(args.config, parse_set(args.set))
    traj = relnav.propagate(sc.initial.x0, sc.timing.dt_s, sc.timing.steps, sc.body.mass_kg, sc.body.inertia_kg_m2)
    t = np.arange(traj.shape[0]) * sc.timing.dt_s
    print(f"{sc.name}: {sc.timing.steps} RK4 steps of {sc.timing.dt_s} s (torque-free)")
    print(f"final state at t = {t[-1]:.2f} s:")
    for label, value in zip(STATE_NAMES, traj[-1]):
        print(f"  {label:>3} = {value: .9f}")
    if args.out:
        with atomic_output_dir(Path(args.out)) as tmp:
            header = "t_s," + ",".join(STATE_NAMES)
            np.savetxt(tmp / "propagation.csv", np.column_stack([t, traj]), delimiter=",", header=header, comments="")
        print(f"wrote {Path(args.out) / 'propagation.csv'}")
    return 0


def cmd_mjcf(args: argparse.Namespace) -> int:
    """Write the scenario's MuJoCo model (MJCF) to a file, for MuJoCo's own viewer."""
    from relnav.mjcf import build_model, write_mjcf

    sc = load_scenario(args.config, parse_set(args.set))
    build_model(sc)  # compile first: a model MuJoCo rejects is never written
    try:
        out = write_mjcf(sc, Path(args.out))
    except OSError as e:
        raise ConfigError(f"--out {args.out}: cannot write: {e.strerror or e}") from None
    print(f"wrote {out} ({sc.thrusters.geometry.count} thrusters, dt = {sc.timing.dt_s} s)")
    print(f"view it with: python -m mujoco.viewer --mjcf {out}")
    return 0


def _command_line() -> str:
    return "relnav " + " ".join(sys.argv[1:])


def cmd_run(args: argparse.Namespace) -> int:
    """One run: MuJoCo truth, camera, both filters, the native propagator; results written."""
    from relnav.runs import print_summary, run_once, write_run

    sc = load_scenario(args.config, parse_set(args.set))
    _refuse_existing_run(Path(args.out), args.force)
    if args.bus or args.connect or args.secure:
        from relnav.bus import BusError, estimator_bus

        try:
            mode = "client" if args.secure and args.connect else args.mode
            with estimator_bus(args.connect or (), mode=mode, secure=args.secure, config_file=args.zenoh_config,
                               on_estimator_loss=args.on_estimator_loss) as bus:
                res = run_once(sc, seed=args.seed, bus=bus, target=args.target)
        except BusError as e:
            raise RunFailure(f"bus run failed: {e}") from None
    else:
        res = run_once(sc, seed=args.seed)
    s = write_run(res, Path(args.out), command=_command_line(), figures=not args.no_figures)
    print_summary(s)
    figs = "" if args.no_figures else " and figures"
    print(f"\nwrote {Path(args.out) / 'run.parquet'}, summary.json{figs} in {args.out}")
    return 0


def _refuse_existing_run(out: Path, force: bool = False) -> None:
    if (out / "campaign.npz").exists() or (out / "trials").exists():
        raise FileExistsError(f"--out {out}: holds a Monte Carlo campaign; choose another directory")
    if (out / "run.parquet").exists() and not force:
        raise FileExistsError(f"--out {out}: already holds results; choose another directory, or --force to replace them")


def cmd_montecarlo(args: argparse.Namespace) -> int:
    """N seeded trials in parallel (Dask), resumable; aggregate statistics and figures."""
    from relnav.montecarlo import run_campaign
    from relnav.runs import print_summary

    sc = load_scenario(args.config, parse_set(args.set))
    if args.trials < 2:
        raise ConfigError(f"--trials {args.trials}: a campaign needs at least 2 trials")
    if (Path(args.out) / "run.parquet").exists():
        raise FileExistsError(f"--out {args.out}: holds a single run; choose another directory")
    res = run_campaign(sc, Path(args.out), args.trials, seed=args.seed, workers=args.workers,
                       scheduler=args.scheduler, progress=not args.quiet, figures=not args.no_figures,
                       command=_command_line())
    s = dict(res.summary)
    s.setdefault("measurements", {"valid": "-", "images": "-", "outliers_injected": "-"})
    s.setdefault("camera_model", sc.camera.model)
    print_summary(s)
    c = res.summary["campaign"]
    rate = c["trials_per_second_now"]
    print(f"\n{c['ran_now']} trials run now ({c['reused']} reused){'' if rate is None else f', {rate:.1f} trials/s'}; "
          f"wrote summary.json, campaign.npz and figures in {args.out}")
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    """Recorded poses (CSV) through both filters, without truth."""
    from relnav import plots
    from relnav.replay import read_log, replay
    from relnav.runs import write_parquet
    from relnav.scenario import scenario_from_dict

    overrides = parse_set(args.set)
    sc = load_scenario(args.config, overrides) if args.config else scenario_from_dict({}, source="<defaults>", overrides=overrides)
    log = read_log(args.log)
    _refuse_existing_run(Path(args.out), args.force)
    cols = replay(sc, log)
    diff = {s: float(np.sqrt(np.nanmean((cols[f"mekf_{s}"] - cols[f"ukf_{s}"]) ** 2))) for s in STATE_NAMES}
    summary = {
        "title": f"replay of {Path(args.log).name}",
        "command": _command_line(),
        "tables": {"RMS of MEKF - UKF per state": [{"state": k, "rms_mekf_minus_ukf": v} for k, v in diff.items()]},
        "frames": int(len(log.t_s)),
        "valid": int(np.sum(log.valid)),
    }
    import json

    with atomic_output_dir(Path(args.out)) as tmp:
        write_parquet(cols, tmp / "run.parquet")
        (tmp / "summary.json").write_text(json.dumps(summary, indent=1), encoding="utf-8")
        plots.run_figures(cols, tmp, has_truth=False)
    print(f"replayed {summary['valid']}/{summary['frames']} frames through MEKF and UKF")
    for k, v in diff.items():
        print(f"  rms(MEKF - UKF) {k:>3} = {v:.4g}")
    print(f"wrote {Path(args.out) / 'run.parquet'}, summary.json and figures in {args.out}")
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from relnav.report import build_report

    out = build_report(Path(args.dir))
    print(f"wrote {out}")
    return 0


def cmd_animate(args: argparse.Namespace) -> int:
    from relnav.animate import animate
    from relnav.runs import read_parquet

    d = Path(args.dir)
    p = d / "run.parquet"
    if not p.exists():
        raise RunFailure(f"{d}: no run.parquet (make one with `relnav run`)")
    cols = read_parquet(p)
    if "truth_rx" not in cols:
        raise RunFailure(f"{p}: has no truth columns (a replay?): the animation compares truth and estimates")
    fid_path = d / "fiducials_body_m.csv"
    fid = np.loadtxt(fid_path, delimiter=",", skiprows=1, ndmin=2) if fid_path.exists() else None
    st = lambda pre: (np.column_stack([cols[f"{pre}_r{a}"] for a in "xyz"]),  # noqa: E731
                      np.column_stack([cols[f"{pre}_q{a}"] for a in "wxyz"]))
    est = {}
    for f in ("ukf", "mekf"):
        if f"{f}_rx" in cols:
            r, q = st(f)
            ok = np.all(np.isfinite(q), axis=1)
            # before the filter starts, show it at the first estimate
            first = int(np.flatnonzero(ok)[0])
            r[:first], q[:first] = r[first], q[first]
            est[f] = (r, q)
    r_true, q_true = st("truth")
    out = Path(args.out) if args.out else d / "animation.gif"
    animate(cols["t_s"], r_true, q_true, est, out, fiducials_body_m=fid, fps=args.fps, max_frames=args.frames)
    print(f"wrote {out}")
    return 0


class RunFailure(RuntimeError):
    """A command could not complete for a reason the user can act on."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="relnav", description=__doc__.splitlines()[0] if __doc__ else None)
    sub = p.add_subparsers(dest="command", required=True)

    sp = sub.add_parser("propagate", help="propagate a scenario's initial state (Rust RK4, torque-free)")
    sp.add_argument("config", help="scenario TOML file")
    sp.add_argument("--out", help="directory to write propagation.csv into")
    sp.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key")
    sp.set_defaults(func=cmd_propagate)

    sp = sub.add_parser("mjcf", help="write a scenario's MuJoCo model (MJCF) for MuJoCo's viewer")
    sp.add_argument("config", help="scenario TOML file")
    sp.add_argument("--out", required=True, help="MJCF file to write (e.g. spheres.xml)")
    sp.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key")
    sp.set_defaults(func=cmd_mjcf)

    sp = sub.add_parser("run", help="one run: MuJoCo truth, camera, MEKF + UKF, propagator; writes DIR/run.parquet")
    sp.add_argument("config", help="scenario TOML file")
    sp.add_argument("--out", required=True, help="directory for run.parquet, summary.json and figures")
    sp.add_argument("--seed", type=int, default=0, help="seed of the air drafts and camera noise (default 0)")
    sp.add_argument("--bus", action="store_true", help="run the filters in the Zenoh estimator process (started on loopback)")
    sp.add_argument("--connect", action="append", metavar="ENDPOINT",
                    help="use the estimator reachable at this Zenoh endpoint (e.g. tcp/10.0.0.2:7447) instead of starting one")
    sp.add_argument("--mode", default="peer", choices=("peer", "client"), help="Zenoh mode with --connect")
    sp.add_argument("--target", default="spheres", help="target id on the bus")
    sp.add_argument("--secure", metavar="LAB",
                    help="mutual TLS + router ACL with the certificates in LAB (python -m relnav.security lab LAB); "
                         "without --connect a TLS router and the estimator are started on loopback")
    sp.add_argument("--zenoh-config", metavar="FILE", help="Zenoh JSON5 config for the simulator's bus session")
    sp.add_argument("--on-estimator-loss", default="fail", choices=("fail", "wait", "restart"),
                    help="if the estimator disappears mid-run: fail (default), wait for it, or restart it (when started here)")
    sp.add_argument("--no-figures", action="store_true", help="skip the figures")
    sp.add_argument("--force", action="store_true", help="replace the results of an earlier run in --out")
    sp.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key, e.g. camera.model=white")
    sp.set_defaults(func=cmd_run)

    sp = sub.add_parser("montecarlo", help="a seeded Monte Carlo campaign on Dask (resumable)")
    sp.add_argument("config", help="scenario TOML file")
    sp.add_argument("--trials", type=int, required=True, help="number of trials (seeds SEED .. SEED+N-1)")
    sp.add_argument("--out", required=True, help="campaign directory (trials/ and the aggregate)")
    sp.add_argument("--workers", type=int, default=2, help="worker processes of the local Dask cluster (default 2)")
    sp.add_argument("--scheduler", help="address of an existing Dask scheduler (e.g. tcp://10.0.0.1:8786)")
    sp.add_argument("--seed", type=int, default=0, help="first seed (default 0)")
    sp.add_argument("--quiet", action="store_true", help="no progress bar")
    sp.add_argument("--no-figures", action="store_true", help="skip the figures")
    sp.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key")
    sp.set_defaults(func=cmd_montecarlo)

    sp = sub.add_parser("replay", help="recorded camera poses (CSV, docs/data-format.md) through both filters")
    sp.add_argument("log", help="CSV log: t_s,rx,ry,rz,qw,qx,qy,qz[,eta2]")
    sp.add_argument("--out", required=True, help="directory for run.parquet, summary.json and figures")
    sp.add_argument("--config", help="scenario TOML with the filter, body and camera settings (default: built-in)")
    sp.add_argument("--force", action="store_true", help="replace the results of an earlier replay in --out")
    sp.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key")
    sp.set_defaults(func=cmd_replay)

    sp = sub.add_parser("report", help="an HTML page of a run or campaign directory")
    sp.add_argument("dir", help="directory written by run, montecarlo or replay")
    sp.set_defaults(func=cmd_report)

    sp = sub.add_parser("animate", help="a 3D animation (GIF or MP4) of a run: true vs estimated attitude")
    sp.add_argument("dir", help="directory written by relnav run")
    sp.add_argument("--out", help="file to write (.gif or .mp4; default DIR/animation.gif)")
    sp.add_argument("--fps", type=int, default=15, help="frames per second (default 15)")
    sp.add_argument("--frames", type=int, default=150, help="number of frames (default 150)")
    sp.set_defaults(func=cmd_animate)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except (ConfigError, FileExistsError, LogError, ReportError, RunFailure, RunError) as e:
        print(f"relnav: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("relnav: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
