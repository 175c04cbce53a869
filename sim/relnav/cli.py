"""The ``relnav`` command.

Every subcommand reports a bad scenario, log, argument or output location as one line on
stderr and exits with status 2, without a traceback and without writing anything; all of
that is found before the work starts (the scenario preflight, :mod:`relnav.preflight`; the
output directory checks and lock, :mod:`relnav.results`). Ctrl-C (or SIGTERM) stops a
command with one line and status 130 (143), leaving the output as it was.

Diagnostics go through :mod:`logging` (logger ``relnav``) to stderr: warnings by default,
more with ``-v`` / ``-vv`` or ``--log-level``. Results and tables go to stdout.
"""

from __future__ import annotations

import argparse
import errno
import logging
import signal
import sys
from pathlib import Path
from types import FrameType
from typing import Any, Callable, NoReturn, Sequence

from relnav.preflight import DEFAULT_TIME_LIMIT_H, Preflight
from relnav.replay import LogError
from relnav.report import ReportError
from relnav.results import OutputError, check_writable_parent, output_dir, register_file, relnav_version
from relnav.scenario import ConfigError, load_scenario

log = logging.getLogger("relnav")


def parse_set(items: Sequence[str] | None) -> dict[str, str]:
    """``["camera.rate_hz=30", ...]`` → ``{"camera.rate_hz": "30"}``."""
    out: dict[str, str] = {}
    for item in items or ():
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE, e.g. --set camera.rate_hz=30")
        out[key.strip()] = value.strip()
    return out


class RunFailure(RuntimeError):
    """A command could not complete for a reason the user can act on."""


class Terminated(BaseException):
    """SIGTERM arrived (raised in the main thread, so every cleanup runs)."""


def _command_line() -> str:
    return "relnav " + " ".join(sys.argv[1:])


def _show(pf: Preflight) -> None:
    for w in pf.warnings:
        log.warning(w)
    log.info(f"preflight: {pf.estimate.what}; about {pf.estimate.peak_bytes / 1e6:.0f} MB, {pf.estimate.seconds:.3g} s")


# ---------------------------------------------------------------------------------------
# Commands
# ---------------------------------------------------------------------------------------


def cmd_propagate(args: argparse.Namespace) -> int:
    """Propagate the scenario's initial state torque-free with the Rust propagator."""
    import numpy as np

    import relnav
    from relnav.metrics import STATE_NAMES
    from relnav.preflight import preflight_propagate

    sc = load_scenario(args.config, parse_set(args.set))
    _show(preflight_propagate(sc))

    def compute() -> tuple[np.ndarray, np.ndarray]:
        traj = relnav.propagate(sc.initial.x0, sc.timing.dt_s, sc.timing.steps, sc.body.mass_kg, sc.body.inertia_kg_m2)
        return np.arange(traj.shape[0]) * sc.timing.dt_s, traj

    if args.out:
        with output_dir(Path(args.out), "propagation", force=args.force, command=_command_line()) as st:
            t, traj = compute()
            header = "t_s," + ",".join(STATE_NAMES)
            np.savetxt(st.path / "propagation.csv", np.column_stack([t, traj]), delimiter=",", header=header, comments="")
    else:
        t, traj = compute()
    print(f"{sc.name}: {sc.timing.steps} RK4 steps of {sc.timing.dt_s} s (torque-free)")
    print(f"final state at t = {t[-1]:.2f} s:")
    for label, value in zip(STATE_NAMES, traj[-1]):
        print(f"  {label:>3} = {value: .9f}")
    if args.out:
        print(f"wrote {Path(args.out) / 'propagation.csv'}")
    return 0


def cmd_mjcf(args: argparse.Namespace) -> int:
    """Write the scenario's MuJoCo model (MJCF) to a file, for MuJoCo's own viewer."""
    from relnav.mjcf import write_mjcf
    from relnav.preflight import preflight_model

    sc = load_scenario(args.config, parse_set(args.set))
    out = Path(args.out)
    if out.is_dir():
        raise OutputError(f"--out {out}: is a directory; give the MJCF file to write (e.g. {out / 'spheres.xml'})")
    check_writable_parent(out, "--out")
    preflight_model(sc)  # compile first: a model MuJoCo rejects is never written
    try:
        written = write_mjcf(sc, out)
    except OSError as e:
        raise OutputError(f"--out {args.out}: cannot write: {e.strerror or e}") from None
    print(f"wrote {written} ({sc.thrusters.geometry.count} thrusters, dt = {sc.timing.dt_s} s)")
    print(f"view it with: python -m mujoco.viewer --mjcf {written}")
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    """One run: MuJoCo truth, camera, both filters, the native propagator; results written."""
    from relnav.health import health_of_tracks
    from relnav.preflight import preflight_run
    from relnav.runs import print_summary, run_once, write_run

    sc = load_scenario(args.config, parse_set(args.set))
    _show(preflight_run(sc, figures=not args.no_figures, time_limit_h=args.time_limit_h))
    with output_dir(Path(args.out), "run", force=args.force, command=_command_line()) as st:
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
        s = write_run(res, st.path, command=_command_line(), figures=not args.no_figures)
    print_summary(s)
    health = health_of_tracks(res.tracks, sc.filter.gate_probability)
    print("\nwhat the filters did")
    for h in health:
        print(f"  {h.line()}")
    for h in health:
        for w in h.warnings(expect_outliers=sc.camera.type1_rate > 0 or sc.camera.model == "student_t"):
            log.warning(w)
    figs = "" if args.no_figures else " and figures"
    print(f"\nwrote {Path(args.out) / 'run.parquet'}, summary.json{figs} in {args.out}")
    return 0


def cmd_montecarlo(args: argparse.Namespace) -> int:
    """N seeded trials in parallel (Dask), resumable; aggregate statistics and figures."""
    from relnav.montecarlo import run_campaign
    from relnav.preflight import preflight_campaign
    from relnav.results import campaign_dir
    from relnav.runs import print_summary

    sc = load_scenario(args.config, parse_set(args.set))
    if args.trials < 2:
        raise ConfigError(f"--trials {args.trials}: a campaign needs at least 2 trials")
    workers = args.workers if not args.scheduler else 1
    _show(preflight_campaign(sc, args.trials, workers, figures=not args.no_figures, time_limit_h=args.time_limit_h))
    with campaign_dir(Path(args.out), command=_command_line()) as out:
        res = run_campaign(sc, out, args.trials, seed=args.seed, workers=args.workers,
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
    """A recorded log (CSV or Parquet, docs/data-format.md) through the filters; streamed (bounded memory)."""
    from relnav.preflight import preflight_replay
    from relnav.replay import scan_log
    from relnav.replay_run import replay_to
    from relnav.scenario import scenario_from_dict

    overrides = parse_set(args.set)
    sc = load_scenario(args.config, overrides) if args.config else scenario_from_dict({}, source="<defaults>", overrides=overrides)
    if sc.filter.init == "truth":
        raise LogError("replay has no truth to start from: use filter.init = 'measurement'")
    log_path = Path(args.log)
    if not log_path.exists():
        raise LogError(f"{log_path}: no such log file")
    with output_dir(Path(args.out), "replay", force=args.force, command=_command_line()) as st:
        spool = st.path / ".log.relnav-tmp-spool"
        try:
            info = scan_log(log_path, spool, sc.thrusters.geometry.wrench_matrix())
            _show(preflight_replay(sc, info, figures=not args.no_figures, time_limit_h=args.time_limit_h))
            res = replay_to(sc, info, st.path, figures=not args.no_figures, command=_command_line())
        finally:
            spool.unlink(missing_ok=True)
    print(f"replayed {info.valid}/{info.rows} frames through {' and '.join(k.upper() for k in sc.filter.kinds)}")
    for k, v in res.rms_diff.items():
        print(f"  rms(MEKF - UKF) {k:>3} = {v:.4g}")
    print("what the filters did")
    for h in res.health:
        print(f"  {h.line()}")
    for name, rows in res.truth_tables.items():
        print(name)
        for row in rows:
            print("  " + ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in row.items()))
    for w in res.summary.get("warnings", []):
        log.warning(w)
    if "figures" in res.summary:
        log.info(f"figures show {res.summary['figures']}")
    figs = "" if args.no_figures else " and figures"
    print(f"wrote {Path(args.out) / 'run.parquet'}, summary.json{figs} in {args.out}")
    return 0


def cmd_tune(args: argparse.Namespace) -> int:
    """The filters' noise intensities from a log (relnav.tune); writes tune.toml and summary.json."""
    import json

    from relnav.replay import read_log
    from relnav.results import json_default
    from relnav.scenario import scenario_from_dict
    from relnav.tune import fragment, summary, tune

    overrides = parse_set(args.set)
    sc = load_scenario(args.config, overrides) if args.config else scenario_from_dict({}, source="<defaults>", overrides=overrides)
    log_path = Path(args.log)
    with output_dir(Path(args.out), "tune", force=args.force, command=_command_line()) as st:
        pl = read_log(log_path, sc.thrusters.geometry.wrench_matrix())
        res = tune(sc, pl, burn_in_s=args.burn_in_s)
        text = fragment(res, log_path.name)
        (st.path / "tune.toml").write_text(text, encoding="utf-8")
        (st.path / "summary.json").write_text(json.dumps(summary(res, log_path, _command_line()), indent=1,
                                                         default=json_default), encoding="utf-8")
    print(text, end="")
    print(f"{res.evaluations} likelihood evaluations in {res.runtime_s:.1f} s; wrote tune.toml and summary.json in {args.out}")
    for n in res.notes:
        log.warning(n)
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from relnav.report import build_report

    out = build_report(Path(args.dir))
    register_file(Path(args.dir), out.name)
    print(f"wrote {out}")
    return 0


ANIMATION_SUFFIXES = (".gif", ".mp4")


def cmd_animate(args: argparse.Namespace) -> int:
    import numpy as np

    from relnav.animate import animate
    from relnav.runs import read_parquet

    d = Path(args.dir)
    out = Path(args.out) if args.out else d / "animation.gif"
    if out.suffix.lower() not in ANIMATION_SUFFIXES:
        raise RunFailure(f"--out {out}: the animation must be a .gif or .mp4 file")
    if out.is_dir():
        raise OutputError(f"--out {out}: is a directory; give the file to write (e.g. {out / 'animation.gif'})")
    check_writable_parent(out, "--out")
    p = d / "run.parquet"
    if not p.exists():
        raise RunFailure(f"{d}: no run.parquet (make one with `relnav run`)")
    try:
        cols = read_parquet(p)
    except Exception as e:  # noqa: BLE001 - pyarrow raises many kinds for a damaged file
        raise RunFailure(f"{p}: cannot read ({str(e).splitlines()[0] if str(e) else type(e).__name__})") from None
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
            if not np.any(ok):
                continue
            # before the filter starts, show it at the first estimate
            first = int(np.flatnonzero(ok)[0])
            r[:first], q[:first] = r[first], q[first]
            est[f] = (r, q)
    r_true, q_true = st("truth")
    animate(cols["t_s"], r_true, q_true, est, out, fiducials_body_m=fid, fps=args.fps, max_frames=args.frames,
            progress=sys.stderr.isatty())
    if out.parent.resolve() == d.resolve():
        register_file(d, out.name)
    print(f"wrote {out}")
    return 0


# ---------------------------------------------------------------------------------------
# Arguments
# ---------------------------------------------------------------------------------------


class _Parser(argparse.ArgumentParser):
    """Argument errors as one line (``relnav: error: ...``), status 2, like every other error."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"relnav: error: {message} (see `{self.prog} --help`)\n")


def _int_at_least(low: int) -> Any:
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if v < low:
            raise argparse.ArgumentTypeError(f"{v}: expected an integer >= {low}")
        return v

    parse.__name__ = f"integer >= {low}"
    return parse


def _nonnegative(unit: str, note: str = "") -> Any:
    """An argparse type: a finite number >= 0 of ``unit``."""
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number of {unit}") from None
        if not 0 <= v < float("inf"):
            raise argparse.ArgumentTypeError(f"{text}: expected {unit} >= 0{note}")
        return v

    parse.__name__ = f"{unit} >= 0"
    return parse


hours_arg = _nonnegative("hours", " (0: no limit)")
seconds_arg = _nonnegative("seconds")


def _common(p: argparse.ArgumentParser, *, top: bool = False) -> None:
    """``-v`` and ``--log-level``, accepted before and after the subcommand."""
    d: dict[str, Any] = {} if top else {"default": argparse.SUPPRESS}
    p.add_argument("-v", "--verbose", action="count", help="more diagnostics on stderr (-v info, -vv debug)",
                   **({"default": 0} if top else d))
    p.add_argument("--log-level", choices=("debug", "info", "warning", "error"), type=str.lower,
                   help="diagnostics from this level up (default warning)", **d)


def _time_limit(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--time-limit-h", type=hours_arg, default=DEFAULT_TIME_LIMIT_H, metavar="HOURS",
                    help=f"refuse a run estimated to take longer (default {DEFAULT_TIME_LIMIT_H:g}; 0: no limit)")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="relnav", description=__doc__.splitlines()[0] if __doc__ else None)
    p.add_argument("--version", action="version", version=f"relnav {relnav_version()}")
    _common(p, top=True)
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    seed = _int_at_least(0)

    sp = sub.add_parser("propagate", help="propagate a scenario's initial state (Rust RK4, torque-free)")
    sp.add_argument("config", help="scenario TOML file")
    sp.add_argument("--out", help="directory to write propagation.csv into")
    sp.add_argument("--force", action="store_true", help="replace an earlier propagation in --out")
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
    sp.add_argument("--seed", type=seed, default=0, help="seed of the air drafts and camera noise (default 0)")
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
    _time_limit(sp)
    sp.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key, e.g. camera.model=white")
    sp.set_defaults(func=cmd_run)

    sp = sub.add_parser("montecarlo", help="a seeded Monte Carlo campaign on Dask (resumable)")
    sp.add_argument("config", help="scenario TOML file")
    sp.add_argument("--trials", type=int, required=True, help="number of trials (seeds SEED .. SEED+N-1)")
    sp.add_argument("--out", required=True, help="campaign directory (trials/ and the aggregate)")
    sp.add_argument("--workers", type=_int_at_least(1), default=2, help="worker processes of the local Dask cluster (default 2)")
    sp.add_argument("--scheduler", help="address of an existing Dask scheduler (e.g. tcp://10.0.0.1:8786)")
    sp.add_argument("--seed", type=seed, default=0, help="first seed (default 0)")
    sp.add_argument("--quiet", action="store_true", help="no progress bar")
    sp.add_argument("--no-figures", action="store_true", help="skip the figures")
    _time_limit(sp)
    sp.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key")
    sp.set_defaults(func=cmd_montecarlo)

    sp = sub.add_parser("replay", help="a recorded log (CSV or Parquet, docs/data-format.md) through the filters")
    sp.add_argument("log", help="CSV or Parquet log: t_s (or t_ns), rx..qz [, eta2, sigma_* or cov_ij, "
                                "*_body_n/_nm, truth_*]; frame in LOG.json (docs/data-format.md)")
    sp.add_argument("--out", required=True, help="directory for run.parquet, summary.json and figures")
    sp.add_argument("--config", help="scenario TOML with the filter, body and camera settings (default: built-in)")
    sp.add_argument("--force", action="store_true", help="replace the results of an earlier replay in --out")
    sp.add_argument("--no-figures", action="store_true", help="skip the figures")
    _time_limit(sp)
    sp.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key")
    sp.set_defaults(func=cmd_replay)

    sp = sub.add_parser("tune", help="estimate the filters' noise intensities from a log (maximum innovation likelihood)")
    sp.add_argument("log", help="CSV or Parquet log (the replay format, docs/data-format.md)")
    sp.add_argument("--config", help="scenario TOML: body, filter and camera settings to start from (default: built-in)")
    sp.add_argument("--out", required=True, help="directory for tune.toml (a fragment to paste) and summary.json")
    sp.add_argument("--burn-in-s", type=seconds_arg, default=2.0, metavar="S",
                    help="seconds at the start of the log left out of the likelihood (default 2)")
    sp.add_argument("--force", action="store_true", help="replace an earlier tuning in --out")
    sp.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key")
    sp.set_defaults(func=cmd_tune)

    sp = sub.add_parser("report", help="an HTML page of a run or campaign directory")
    sp.add_argument("dir", help="directory written by run, montecarlo or replay")
    sp.set_defaults(func=cmd_report)

    sp = sub.add_parser("animate", help="a 3D animation (GIF or MP4) of a run: true vs estimated attitude")
    sp.add_argument("dir", help="directory written by relnav run")
    sp.add_argument("--out", help="file to write (.gif or .mp4; default DIR/animation.gif)")
    sp.add_argument("--fps", type=_int_at_least(1), default=15, help="frames per second (default 15)")
    sp.add_argument("--frames", type=_int_at_least(1), default=150, help="number of frames (default 150)")
    sp.set_defaults(func=cmd_animate)

    for sp in sub.choices.values():
        _common(sp)
    return p


# ---------------------------------------------------------------------------------------
# Entry point
# ---------------------------------------------------------------------------------------


class _Formatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        return f"relnav: {record.levelname.lower()}: {record.getMessage()}"


def setup_logging(verbose: int = 0, level: str | None = None) -> None:
    """Diagnostics of the ``relnav`` loggers to stderr, one line each."""
    lvl = getattr(logging, level.upper()) if level else (logging.DEBUG if verbose >= 2 else logging.INFO if verbose else
                                                         logging.WARNING)
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_Formatter())
    log.handlers[:] = [handler]
    log.setLevel(lvl)
    log.propagate = False


def _on_sigterm(signum: int, frame: FrameType | None) -> None:
    raise Terminated()


def _user_errors() -> tuple[type[BaseException], ...]:
    """The exceptions that are the user's to fix (one line, status 2). The run and campaign
    modules (MuJoCo, OpenCV, Dask) are imported only by the commands that use them, so
    their error types are looked up only if they were."""
    types: list[type[BaseException]] = [ConfigError, FileExistsError, LogError, OutputError, ReportError, RunFailure]
    for module, name in (("relnav.runs", "RunError"), ("relnav.montecarlo", "CampaignError"), ("relnav.tune", "TuneError")):
        m = sys.modules.get(module)
        if m is not None:
            types.append(getattr(m, name))
    return tuple(types)


#: OSError numbers that are the machine's state, not a bug: one line, status 1.
_ENVIRONMENT_ERRNO = {errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM, errno.EIO, errno.EMFILE}


def run_command(prog: str, call: Callable[[], int], user_errors: Callable[[], tuple[type[BaseException], ...]],
                *, catch_sigterm: bool = True) -> int:
    """``call()``'s status, with the exit statuses of relnav's command lines: a user's error
    (``user_errors()``) is one line ``PROG: error: ...`` and 2, the machine's state (a full
    disk, no permission: ``_ENVIRONMENT_ERRNO``) one line and 1, Ctrl-C 130, SIGTERM 143
    (raised as :class:`Terminated` in the main thread so that every cleanup runs; the
    previous handler is put back). Anything else is a bug and keeps its traceback."""
    previous = signal.signal(signal.SIGTERM, _on_sigterm) if catch_sigterm else None
    try:
        return int(call())
    except Exception as e:
        if isinstance(e, user_errors()):
            print(f"{prog}: error: {e}", file=sys.stderr)
            return 2
        if isinstance(e, OSError) and e.errno in _ENVIRONMENT_ERRNO:
            where = f"{e.filename}: " if e.filename else ""
            print(f"{prog}: error: {where}{e.strerror or e}", file=sys.stderr)
            return 1
        raise
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except Terminated:
        print(f"{prog}: terminated", file=sys.stderr)
        return 143
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    setup_logging(args.verbose or 0, args.log_level)
    return run_command("relnav", lambda: args.func(args), _user_errors)


if __name__ == "__main__":
    sys.exit(main())
