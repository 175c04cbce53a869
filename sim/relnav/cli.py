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

from relnav.scenario import ConfigError, load_scenario
from relnav.results import atomic_output_dir

STATE_LABELS = ("rx", "ry", "rz", "vx", "vy", "vz", "qw", "qx", "qy", "qz", "wx", "wy", "wz")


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
    for label, value in zip(STATE_LABELS, traj[-1]):
        print(f"  {label:>3} = {value: .9f}")
    if args.out:
        with atomic_output_dir(Path(args.out)) as tmp:
            header = "t_s," + ",".join(STATE_LABELS)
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
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except (ConfigError, FileExistsError) as e:
        print(f"relnav: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
