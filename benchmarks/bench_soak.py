"""Soak benchmark: many targets at a camera rate for a long time through a router, secure
(mutual TLS on QUIC or TLS links, the ACL on the router) against the same load without
security (plain TCP), in alternating blocks so that machine noise hits both alike.

Two stacks run side by side for the whole benchmark, each a router process
(``python -m relnav.bus router``) and an estimator process connected to it as a client:

- *secure*: a throwaway lab (``relnav.security.make_lab``), router on ``quic/`` (or
  ``tls/``, ``--transport``) with mutual TLS and the access-control policy, estimator and
  simulators with their own certificates;
- *plain*: router on ``tcp/``, no certificates, no ACL.

The load comes from ``--sim-procs`` processes per block (``--block-s`` seconds), each
driving its share of the targets (names ``soak<i>``, split evenly):

- ``--load rust`` (the default): ``target/release/relnav-loadgen``, the same v1 protocol as
  the simulator (configure, poses with sequence numbers, end of run; estimates matched by
  sequence number) for a few percent of a core; build it with
  ``cargo build --release -p relnav-loadgen``;
- ``--load python``: ``Bus.run_many(pace="realtime", rate_hz=...)`` in Python processes,
  the simulator itself; at 50 targets x 100 Hz these need about two cores on their own (one
  pose round trip costs 0.4 ms of Python CPU), so on a 2-core machine they starve the
  processes being measured.

Blocks alternate secure, plain, plain, secure, ... until each stack has had ``--minutes``
of load. Reported per stack: poses due, sent, answered, lost (sequence gaps at the
estimator), missing, unanswered, outages; the latency from putting a pose to receiving its
UKF estimate (p50, p99, max, exact over every pose; with the Rust load the first second of
each block is left out, its start-up transient would dominate p99); the estimator's resident memory (VmRSS)
at the start, the end and after every block; the CPU shares (CPU seconds per second of
load) of the estimator, the load generators and the router.

``--queue-batches 16`` gives every link a transmit queue of 16 batches instead of Zenoh's 2
(docs/security.md: with 2, a QUIC congestion-window dip after UDP receive-buffer drops
fills the queue, a blocking put in the router stalls it, and 5 s later Zenoh closes the
link). ``ZENOH_RUNTIME`` in the environment reaches every process; without it relnav-loadgen
uses its own (receive and transmit on the application thread) and the others Zenoh's.

``--attack`` (issue 15) measures instead what a hostile camera costs the legitimate targets:
one stack (``--attack-stack``, plain by default), two arms alternating block by block on the
same router and estimator processes, *clean* (the load alone) and *attacked* (the same load
plus a ``target/release/relnav-attacker`` process for the whole block: junk for 2 000 new
target ids, unconfigured poses, malformed configurations, far-future poses (+2 000 s,
+1e4 s), ``seq = 2**64 - 1`` and 1e6 N m torques on its own targets, wrong-run-id
end-of-runs with the shutdown flag on the legitimate targets' control keys, a 1 MB payload a
second; ``--attack-rate`` messages a second). The legitimate targets' latency and counts
are reported per arm, with the p99 ratio.

    .venv/bin/python benchmarks/bench_soak.py                       # 50 targets, 100 Hz, 10 min each
    .venv/bin/python benchmarks/bench_soak.py --minutes 1 --block-s 20   # a shorter check
    .venv/bin/python benchmarks/bench_soak.py --attack --minutes 3 --block-s 20 --out benchmarks/results/x.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
LOADGEN = ROOT / "target" / "release" / "relnav-loadgen"
ATTACKER = ROOT / "target" / "release" / "relnav-attacker"
#: relnav-loadgen's integer counts summed over processes and blocks
RUST_COUNTS = ("poses", "sent", "skipped", "put_errors", "answered", "answered_mekf", "unanswered", "duplicates", "unexpected",
               "final_statuses", "received", "rejected", "lost", "missing", "gated_mekf", "gated_ukf", "filter_errors",
               "estimator_outages", "late_ticks")
sys.path.insert(0, str(ROOT / "tests"))

from relnav import bus, security  # noqa: E402
from bus_support import default_setup, start_router, stop_process, white_pose_stream  # noqa: E402


def machine() -> str:
    model = "unknown CPU"
    try:
        for line in subprocess.run(["lscpu"], capture_output=True, text=True).stdout.splitlines():
            if line.startswith("Model name"):
                model = line.split(":", 1)[1].strip()
    except OSError:
        pass
    return f"{model}, {os.cpu_count()} cores, {platform.system()} {platform.release()}"


def rss_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise RuntimeError(f"no VmRSS for pid {pid}")


def cpu_s(pid: int) -> float:
    f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")


# ---------------------------------------------------------------------------------------
# One simulator process: one block of one stack
# ---------------------------------------------------------------------------------------


def worker(args: argparse.Namespace) -> int:
    import faulthandler

    # A watchdog: if this block is not done long after it should be, print every thread's
    # stack (to the orchestrator, which reports it) and exit.
    faulthandler.dump_traceback_later(args.seconds * 3 + 90, exit=True)
    n = int(round(args.rate * args.seconds))
    setup = default_setup()
    targets = [f"{args.prefix_name}{i}" for i in range(args.first, args.first + args.count)]
    streams = {t: white_pose_stream(n, dt_s=1.0 / args.rate, seed=args.seed + i)[0] for i, t in enumerate(targets)}
    c0 = time.process_time()
    with bus.Bus(mode="client", config_file=args.config, on_estimator_loss="wait", recovery_timeout_s=30, express=not args.batching) as b:
        b.wait_for_estimator(timeout_s=30)
        t0 = time.perf_counter()
        runs = b.run_many({t: (s, setup) for t, s in streams.items()}, pace="realtime", rate_hz=args.rate, timeout_s=60, max_in_flight=200)
        wall = time.perf_counter() - t0
    lat = np.concatenate([r.latency_s("ukf") for r in runs.values()])
    keys = ("received", "rejected", "lost", "missing", "unanswered", "skipped")
    counts = {k: int(sum(r.status[k] for r in runs.values())) for k in keys}
    counts["sent"] = int(sum(r.sent for r in runs.values()))
    counts["poses"] = n * len(targets)
    counts["answered"] = int(sum(int(r.answered().sum()) for r in runs.values()))
    counts["gaps"] = int(sum(len(r.gaps) for r in runs.values()))
    np.savez(args.out, latency_s=lat, counts=json.dumps(counts), wall_s=wall, cpu_s=time.process_time() - c0)
    return 0


# ---------------------------------------------------------------------------------------
# The orchestrator
# ---------------------------------------------------------------------------------------


class Stack:
    """A router process and an estimator process connected to it."""

    def __init__(self, name: str, tmp: Path, router_cfg: dict, estimator_cfg: dict, sim_cfg: dict, listen: str, batching: bool = False) -> None:
        self.name = name
        self.files = {k: security.write_config(tmp / f"{name}-{k}.json5", c) for k, c in (("router", router_cfg), ("estimator", estimator_cfg), ("sim", sim_cfg))}
        self.router = start_router(listen, tmp / f"{name}-router.log", zenoh_config=self.files["router"])
        self.est = bus.EstimatorProcess(
            mode="client", log_path=tmp / f"{name}-estimator.log",
            extra_args=["--zenoh-config", str(self.files["estimator"]), "--log", "warn", "--max-targets", "256"] + (["--batching"] if batching else []),
        ).start()
        self.latency: list[np.ndarray] = []
        #: (block, p50, p99) of each block's latencies (ms), for paired comparisons
        self.block_latency: list[tuple[int, float, float]] = []
        self.counts: dict[str, int] = {}
        self.wall_s = 0.0
        self.sim_cpu_s = 0.0
        self.est_cpu_s = 0.0
        self.router_cpu_s = 0.0
        self.max_lateness_ms = 0.0
        self.rss: list[tuple[float, int]] = []
        #: run a relnav-attacker beside the load in every block of this arm
        self.attacker = False
        self.attack_counts: dict[str, float] = {}
        self.attacker_cpu_s = 0.0
        self.children_cpu_s = 0.0
        self.owner = True

    def twin(self, name: str) -> "Stack":
        """Another arm on the same processes, with accumulators of its own."""
        t = object.__new__(Stack)
        t.__dict__.update(self.__dict__)
        t.name, t.latency, t.counts, t.rss, t.attack_counts, t.block_latency = name, [], {}, [], {}, []
        t.wall_s = t.sim_cpu_s = t.est_cpu_s = t.router_cpu_s = t.max_lateness_ms = t.attacker_cpu_s = t.children_cpu_s = 0.0
        t.owner = False
        return t

    def add(self, res: dict) -> None:
        for k, v in res["counts"].items():
            self.counts[k] = self.counts.get(k, 0) + v

    def close(self) -> None:
        if self.owner:
            self.est.stop()
            stop_process(self.router)


def load_command(stack: Stack, args: argparse.Namespace, tmp: Path, block: int, worker_i: int, first: int, count: int) -> tuple[list[str], Path]:
    """The command of one load process of one block, and the file it leaves its result in."""
    seed = 1000 * block + first
    if args.load == "rust":
        out = tmp / f"{stack.name}-b{block}-w{worker_i}.json"
        cmd = [str(LOADGEN), "--zenoh-config", str(stack.files["sim"]), "--first", str(first), "--targets", str(count),
               "--rate-hz", str(args.rate), "--seconds", str(args.block_s), "--seed", str(seed), "--out", str(out),
               "--latency-out", str(out.with_suffix(".f32")), "--setup-timeout-s", "30", "--drain-s", "30"]
    else:
        out = tmp / f"{stack.name}-b{block}-w{worker_i}.npz"
        cmd = [sys.executable, __file__, "worker", "--config", str(stack.files["sim"]), "--first", str(first), "--count", str(count),
               "--rate", str(args.rate), "--seconds", str(args.block_s), "--seed", str(seed), "--out", str(out)]
    cmd += ["--batching"] if args.batching else []
    return cmd, out


def collect(stack: Stack, args: argparse.Namespace, out: Path) -> None:
    """Add one load process's result to its stack (and delete its files)."""
    if args.load == "rust":
        res = json.loads(out.read_text())
        lat_file = out.with_suffix(".f32")
        stack.latency.append(np.fromfile(lat_file, dtype="<f4").astype(np.float64) * 1e-6)
        stack.add({"counts": {k: int(res[k]) for k in RUST_COUNTS}})
        stack.sim_cpu_s += float(res["cpu_s"])
        stack.max_lateness_ms = max(stack.max_lateness_ms, float(res["max_lateness_ms"]))
        lat_file.unlink()
    else:
        with np.load(out) as z:
            stack.latency.append(z["latency_s"])
            stack.add({"counts": json.loads(str(z["counts"]))})
            stack.sim_cpu_s += float(z["cpu_s"])
    out.unlink()


def run_block(stack: Stack, args: argparse.Namespace, tmp: Path, block: int) -> None:
    per = [args.targets // args.sim_procs + (1 if i < args.targets % args.sim_procs else 0) for i in range(args.sim_procs)]
    procs = []
    first = 0
    c_est, c_router = cpu_s(stack.est.pid), cpu_s(stack.router.pid)
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    c_children = ru.ru_utime + ru.ru_stime
    t0 = time.monotonic()
    attacker = None
    if stack.attacker:
        attack_out = tmp / f"{stack.name}-b{block}-attack.json"
        attacker = subprocess.Popen(
            [str(ATTACKER), "--zenoh-config", str(stack.files["sim"]), "--seconds", str(args.block_s), "--rate-hz", str(args.attack_rate),
             "--victims", str(args.targets), "--seed", str(block), "--out", str(attack_out), "--big-every-s", str(args.attack_big_every_s)]
            + (["--kinds", args.attack_kinds] if args.attack_kinds else [])
            + (["--prefix", args.attack_prefix] if args.attack_prefix else []),
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    for i, count in enumerate(per):
        cmd, out = load_command(stack, args, tmp, block, i, first, count)
        procs.append((subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT), out))
        first += count
    try:
        for p, out in procs:
            try:
                so, _ = p.communicate(timeout=args.block_s * 3 + 150)
            except subprocess.TimeoutExpired:
                p.kill()
                so, _ = p.communicate(timeout=10)
                raise RuntimeError(f"{stack.name} block {block}: a load process timed out:\n{so.decode(errors='replace')[-3000:]}")
            if p.returncode != 0:
                raise RuntimeError(f"{stack.name} block {block}: a load process failed:\n{so.decode(errors='replace')[-3000:]}")
            collect(stack, args, out)
        if attacker is not None:
            so, _ = attacker.communicate(timeout=args.block_s * 3 + 60)
            if attacker.returncode != 0:
                raise RuntimeError(f"{stack.name} block {block}: the attacker failed:\n{so.decode(errors='replace')[-3000:]}")
            for k, v in json.loads(attack_out.read_text()).items():
                stack.attack_counts[k] = stack.attack_counts.get(k, 0) + v
            attack_out.unlink()
    finally:  # interrupted or failed: no load process outlives its block
        for p in [p for p, _ in procs] + ([attacker] if attacker is not None else []):
            if p.poll() is None:
                p.kill()
                p.wait(10)
    for who, proc in (("estimator", stack.est.proc), ("router", stack.router)):
        if proc is not None and proc.poll() is not None:
            log = stack.est.log_text() if who == "estimator" else ""
            raise RuntimeError(f"{stack.name} block {block}: the {who} process died (exit code {proc.returncode}) during the block"
                               + (f"; the end of its log:\n{log[-3000:]}" if log else ""))
    wall = time.monotonic() - t0
    stack.wall_s += wall
    mine = np.concatenate(stack.latency[-len(procs):]) * 1e3 if procs else np.zeros(0)
    if mine.size:
        stack.block_latency.append((block, round(float(np.percentile(mine, 50)), 3), round(float(np.percentile(mine, 99)), 3)))
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    # the children reaped in this block: the load processes and the attacker (if any)
    stack.children_cpu_s += ru.ru_utime + ru.ru_stime - c_children
    stack.est_cpu_s += cpu_s(stack.est.pid) - c_est
    stack.router_cpu_s += cpu_s(stack.router.pid) - c_router
    stack.rss.append((round(stack.wall_s, 1), rss_kib(stack.est.pid)))


def summary(stack: Stack) -> dict:
    lat = np.concatenate(stack.latency) * 1e3 if stack.latency else np.zeros(0)
    return {
        "counts": stack.counts,
        "latency_ms": {
            "p50": float(np.percentile(lat, 50)), "p99": float(np.percentile(lat, 99)), "max": float(lat.max()), "n": int(lat.size),
        } if lat.size else {},
        "load_s": round(stack.wall_s, 1),
        "estimator_rss_kib_start_end": [stack.rss[0][1], stack.rss[-1][1]] if stack.rss else [],
        "estimator_rss_kib_by_block": stack.rss,
        "estimator_cpu_share": round(stack.est_cpu_s / stack.wall_s, 3) if stack.wall_s else None,
        "load_cpu_share": round(stack.sim_cpu_s / stack.wall_s, 3) if stack.wall_s else None,
        "router_cpu_share": round(stack.router_cpu_s / stack.wall_s, 3) if stack.wall_s else None,
        # the load processes and the attacker together (getrusage of the children reaped)
        "load_and_attacker_cpu_share": round(stack.children_cpu_s / stack.wall_s, 3) if stack.wall_s else None,
        **({"load_max_lateness_ms": stack.max_lateness_ms} if stack.max_lateness_ms else {}),
        **({"attack": stack.attack_counts} if stack.attacker else {}),
        "latency_ms_by_block": stack.block_latency,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd")
    w = sub.add_parser("worker", help=argparse.SUPPRESS)
    w.add_argument("--config", required=True)
    w.add_argument("--first", type=int, required=True)
    w.add_argument("--count", type=int, required=True)
    w.add_argument("--rate", type=float, required=True)
    w.add_argument("--seconds", type=float, required=True)
    w.add_argument("--seed", type=int, default=0)
    w.add_argument("--prefix-name", default="soak")
    w.add_argument("--out", required=True)
    w.add_argument("--batching", action="store_true")
    ap.add_argument("--targets", type=int, default=50)
    ap.add_argument("--rate", type=float, default=100.0, help="poses per second per target")
    ap.add_argument("--minutes", type=float, default=10.0, help="load per stack")
    ap.add_argument("--block-s", type=float, default=20.0, help="length of one block (one Bus.run_many per simulator)")
    ap.add_argument("--sim-procs", type=int, default=2, help="load processes sharing the targets")
    ap.add_argument("--load", choices=("rust", "python"), default="rust",
                    help="load generator: target/release/relnav-loadgen (default) or the Python simulator (Bus.run_many)")
    ap.add_argument("--transport", choices=security.SECURE_PROTOCOLS, default=security.DEFAULT_TRANSPORT)
    ap.add_argument("--no-plain", action="store_true", help="only the secure stack")
    ap.add_argument("--block-wait-s", type=float, default=None,
                    help="how long a blocked put may wait for queue space before Zenoh closes the link "
                         "(transport.link.tx.queue.congestion_control.block.wait_before_close; Zenoh's default is 5 s)")
    ap.add_argument("--queue-batches", type=int, default=None,
                    help="batches in each link's transmit queue (transport.link.tx.queue.size.data, 1..16; Zenoh's default is 2): "
                         "more room to ride out a QUIC congestion-window dip before a blocking put waits")
    ap.add_argument("--batching", action="store_true",
                    help="let Zenoh batch small messages on every link (estimator --batching, Bus(express=False)): fewer packets, a little more latency")
    ap.add_argument("--attack", action="store_true",
                    help="compare the load alone with the load plus relnav-attacker, alternating blocks on one stack (see the module doc)")
    ap.add_argument("--attack-stack", choices=("plain", "secure"), default="plain",
                    help="the stack of --attack (secure: the attacker holds a camera certificate)")
    ap.add_argument("--attack-rate", type=float, default=1000.0, help="the attacker's messages per second")
    ap.add_argument("--attack-kinds", help="only these kinds of hostile message (relnav-attacker --kinds), comma-separated")
    ap.add_argument("--attack-big-every-s", type=float, default=1.0, help="seconds between the attacker's 1 MB payloads (0: none)")
    ap.add_argument("--attack-prefix", help="the attacker's key prefix (default relnav; another one, which no estimator "
                    "subscribes, sends the same traffic through the router to nobody: the attacker's cost without the estimator's)")
    ap.add_argument("--out", type=Path, help="write the results as JSON here")
    args = ap.parse_args(argv)
    if args.cmd == "worker":
        return worker(args)
    if args.load == "rust" and not LOADGEN.is_file():
        ap.error(f"{LOADGEN} not found: build it with `cargo build --release -p relnav-loadgen` (or use --load python)")
    if args.attack and not ATTACKER.is_file():
        ap.error(f"{ATTACKER} not found: build it with `cargo build --release -p relnav-loadgen`")
    if args.queue_batches is not None and not 1 <= args.queue_batches <= 16:
        ap.error(f"--queue-batches must be in 1..16, got {args.queue_batches}")
    if args.targets < 1 or args.sim_procs < 1 or args.sim_procs > args.targets:
        ap.error(f"need 1 <= --sim-procs <= --targets, got {args.sim_procs} and {args.targets}")

    tmp = Path(tempfile.mkdtemp(prefix="bench_soak_"))
    lab = security.make_lab(tmp / "lab")
    sec_ep = bus.free_endpoint(args.transport)
    plain_ep = bus.free_endpoint("tcp")
    plain = lambda mode, **kw: {  # noqa: E731
        "mode": mode, "listen": {"endpoints": kw.get("listen", [])}, "connect": {"endpoints": kw.get("connect", [])},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    }
    queue: dict = {}
    if args.block_wait_s is not None:
        queue["congestion_control"] = {"block": {"wait_before_close": int(args.block_wait_s * 1e6)}}
    if args.queue_batches is not None:
        queue["size"] = {"data": args.queue_batches}
    extra = {"transport": {"link": {"tx": {"queue": queue}}}} if queue else {}
    secure_router = security.router_config(lab, [sec_ep], extra=extra)
    secure_est = security.client_config(lab, security.ESTIMATOR, [sec_ep], extra=extra)
    secure_sim = security.client_config(lab, security.CAMERA, [sec_ep], extra=extra)
    plain_cfg = lambda mode, **kw: security._merge(plain(mode, **kw), extra)  # noqa: E731
    stacks: list[Stack] = []
    try:
        if args.attack:
            if args.attack_stack == "secure":
                base = Stack("clean", tmp, secure_router, secure_est, secure_sim, sec_ep, args.batching)
            else:
                base = Stack("clean", tmp, plain_cfg("router", listen=[plain_ep]), plain_cfg("client", connect=[plain_ep]),
                             plain_cfg("client", connect=[plain_ep]), plain_ep, args.batching)
            attacked = base.twin("attacked")
            attacked.attacker = True
            stacks += [base, attacked]
        else:
            stacks.append(Stack(
                "secure", tmp, secure_router, secure_est, secure_sim, sec_ep, args.batching,
            ))
        if not args.no_plain and not args.attack:
            stacks.append(Stack("plain", tmp, plain_cfg("router", listen=[plain_ep]), plain_cfg("client", connect=[plain_ep]),
                                plain_cfg("client", connect=[plain_ep]), plain_ep, args.batching))
        blocks = max(1, int(round(args.minutes * 60 / args.block_s)))
        print(f"machine: {machine()}; {args.targets} targets at {args.rate:g} Hz, {blocks} blocks of {args.block_s:g} s per stack "
              f"({args.sim_procs} {args.load} load processes), secure transport {args.transport}", flush=True)
        t_start = time.monotonic()
        for b in range(blocks):
            order = stacks if b % 2 == 0 else stacks[::-1]
            for st in order:
                run_block(st, args, tmp, b)
                c = st.counts
                outages = c.get("gaps", c.get("estimator_outages"))
                print(f"  block {b + 1}/{blocks} {st.name:6s}: sent {c['sent']}, answered {c['answered']}, lost {c['lost']}, "
                      f"missing {c['missing']}, unanswered {c['unanswered']}, outages {outages}, estimator RSS {st.rss[-1][1]} KiB, "
                      f"CPU est/load/router {st.est_cpu_s / st.wall_s:.2f}/{st.sim_cpu_s / st.wall_s:.2f}/{st.router_cpu_s / st.wall_s:.2f} "
                      f"({time.monotonic() - t_start:.0f} s)", flush=True)
        results = {"machine": machine(), "targets": args.targets, "rate_hz": args.rate, "block_s": args.block_s, "blocks": blocks,
                   "load": args.load, "sim_procs": args.sim_procs, "secure_transport": args.transport, "batching": args.batching, "block_wait_s": args.block_wait_s,
                   "queue_batches": args.queue_batches, "zenoh_runtime": os.environ.get("ZENOH_RUNTIME"),
                   # the scheduling priority every process of the stack inherits (`nice -n -10 python ...`)
                   "niceness": os.nice(0),
                   "attack": ({"stack": args.attack_stack, "rate_hz": args.attack_rate, "kinds": args.attack_kinds or "all",
                               "big_every_s": args.attack_big_every_s, "prefix": args.attack_prefix or "relnav"} if args.attack else None),
                   "stacks": {s.name: summary(s) for s in stacks}}
    finally:
        for st in stacks:
            st.close()
    print(json.dumps(results, indent=2))
    c, a = (results["stacks"].get(k, {}).get("latency_ms") for k in ("clean", "attacked"))
    if c and a:
        print(f"legitimate targets' latency p50 clean/attacked {c['p50']:.2f}/{a['p50']:.2f} ms ({a['p50'] / c['p50']:.2f}x), "
              f"p99 {c['p99']:.2f}/{a['p99']:.2f} ms ({a['p99'] / c['p99']:.2f}x), max {c['max']:.1f}/{a['max']:.1f} ms")
        # blocks alternate clean, attacked, attacked, clean, ...: block b of both arms ran
        # back to back, so their ratio sees the same machine
        cb = {b: (p50, p99) for b, p50, p99 in results["stacks"]["clean"]["latency_ms_by_block"]}
        ratios = [(p99 / cb[b][1], p50 / cb[b][0]) for b, p50, p99 in results["stacks"]["attacked"]["latency_ms_by_block"] if b in cb]
        if ratios:
            r99, r50 = np.median([r[0] for r in ratios]), np.median([r[1] for r in ratios])
            results["paired_median_ratio_attacked_over_clean"] = {"p50": round(float(r50), 3), "p99": round(float(r99), 3), "pairs": len(ratios)}
            print(f"paired by block ({len(ratios)} pairs): median attacked/clean p50 {r50:.2f}x, p99 {r99:.2f}x")
    s, p = (results["stacks"].get(k, {}).get("latency_ms") for k in ("secure", "plain"))
    if s and p:
        print(f"latency p50 secure/plain {s['p50']:.2f}/{p['p50']:.2f} ms ({s['p50'] / p['p50']:.2f}x), "
              f"p99 {s['p99']:.2f}/{p['p99']:.2f} ms ({s['p99'] / p['p99']:.2f}x)")
    if args.out:
        tmp_out = args.out.with_name(args.out.name + ".tmp")
        tmp_out.write_text(json.dumps(results, indent=2))
        os.replace(tmp_out, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
