"""Bus benchmark: pose-to-estimate latency through the real estimator against a bare Zenoh
round trip of the same payload sizes, measured side by side in one run; and the highest pose
rate the estimator sustains with nothing lost, for 1 and for 50 targets.

Latency: a pose (448 bytes) is put by the simulator's Zenoh session; the estimator runs
the MEKF and then the UKF and publishes both estimates (1368 bytes each); the latency of a
pose is the time until its UKF estimate (the second) arrives. The bare reference is
``relnav-zenoh-pong``: a 448-byte ping answered from the subscriber callback with two
1368-byte replies, same Python publisher, same pacing loop, same session settings
(peer to peer on 127.0.0.1, express, blocking congestion control). Both are measured in
alternating blocks so machine noise hits them alike.

Throughput: poses are put open-loop at a fixed rate (per target, all targets interleaved);
a rate is *sustained* if every pose is answered, the estimator reports nothing lost or
missing, and the backlog does not grow (the p99 latency stays under 20 ms). Also reported:
the flow-controlled rate (at most ``window`` poses in flight per target), which is what
``Bus.run(pace="flow")`` achieves. Each step records the CPU share of the estimator process
and of this (simulator) process, to show which side saturates first.

    .venv/bin/python benchmarks/bench_bus.py            # full run (~2 minutes)
    .venv/bin/python benchmarks/bench_bus.py --quick    # a smoke run
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from relnav import bus  # noqa: E402
from relnav.results import machine_description
from bus_support import default_setup, white_pose_stream  # noqa: E402


def pct(a: np.ndarray) -> dict[str, float]:
    a = np.asarray(a) * 1e6
    return {"p50_us": float(np.percentile(a, 50)), "p99_us": float(np.percentile(a, 99)), "max_us": float(a.max()), "n": int(a.size)}


class Pong:
    """The bare reference: relnav-zenoh-pong and a Python pinger on its own session."""

    def __init__(self, log_dir: Path) -> None:
        exe = bus.find_estimator().with_name("relnav-zenoh-pong")
        self.ep = bus.tcp_endpoint()
        self.log = open(log_dir / "pong.log", "wb")
        self.proc = subprocess.Popen([str(exe), "--listen", self.ep], stdout=self.log, stderr=subprocess.STDOUT)
        import zenoh

        self.session = zenoh.open(bus.zenoh_config("peer", connect=[self.ep]))
        self.cond = threading.Condition()
        self.got: dict[int, list[int]] = {}
        self.sub = self.session.declare_subscriber("relnav-bench/pong", self._on)
        self.pub = self.session.declare_publisher("relnav-bench/ping", congestion_control=zenoh.CongestionControl.BLOCK, express=True)
        deadline = time.monotonic() + 20
        while not self.pub.matching_status.matching:
            if time.monotonic() > deadline:
                raise RuntimeError("pong never subscribed")
            time.sleep(0.01)
        time.sleep(0.2)  # let its publisher learn our subscriber too

    def _on(self, sample) -> None:
        now = time.perf_counter_ns()
        b = sample.payload.to_bytes()
        k = int.from_bytes(b[:8], "little")
        with self.cond:
            self.got.setdefault(k, []).append(now)
            self.cond.notify_all()

    def run(self, n: int, rate_hz: float, base: int) -> np.ndarray:
        payload = bytearray(448)
        sent = np.zeros(n, dtype=np.int64)
        t0 = time.perf_counter()
        for i in range(n):
            bus.sleep_until(t0 + i / rate_hz)  # the same pacing as Bus.run(pace="realtime")
            payload[:8] = (base + i).to_bytes(8, "little")
            sent[i] = time.perf_counter_ns()
            self.pub.put(bytes(payload))
        deadline = time.monotonic() + 10
        with self.cond:
            while sum(1 for i in range(n) if len(self.got.get(base + i, ())) >= 2) < n:
                if time.monotonic() > deadline:
                    raise RuntimeError("pong replies missing")
                self.cond.wait(0.1)
            recv = np.array([self.got[base + i][1] for i in range(n)], dtype=np.int64)
        return (recv - sent) * 1e-9

    def close(self) -> None:
        for e in (self.sub, self.pub):
            e.undeclare()
        self.session.close()
        self.proc.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(10)
        self.log.close()


def latency(b: bus.Bus, pong: Pong, rate_hz: float, seconds: float, blocks: int) -> dict:
    n = int(rate_hz * seconds / blocks)
    setup = default_setup()
    est, bare, compute = [], [], []
    for blk in range(blocks):
        stream, _ = white_pose_stream(n, dt_s=1.0 / rate_hz, seed=blk)
        run = b.run("lat", stream, setup, pace="realtime", rate_hz=rate_hz, timeout_s=60)
        st = run.status
        if st["lost"] or st["missing"] or st["rejected"]:
            raise RuntimeError(f"latency run lost messages: {st}")
        est.append(run.latency_s("ukf"))
        compute.append(run.tracks["mekf"].compute_ns + run.tracks["ukf"].compute_ns)
        bare.append(pong.run(n, rate_hz, base=blk * 10_000_000 + int(rate_hz) * 1000))
    e, p = np.concatenate(est), np.concatenate(bare)
    out = {"rate_hz": rate_hz, "estimator": pct(e), "bare": pct(p), "compute": pct(np.concatenate(compute) * 1e-9)}
    out["p99_ratio"] = out["estimator"]["p99_us"] / out["bare"]["p99_us"]
    out["p50_ratio"] = out["estimator"]["p50_us"] / out["bare"]["p50_us"]
    return out


def proc_cpu_s(pid: int) -> float:
    """User + system CPU time of a process (s)."""
    import os

    f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")


def sustained(b: bus.Bus, est_pid: int, targets: int, rates_hz: list[float], seconds: float) -> dict:
    setup = default_setup()
    results = []
    best = 0.0
    for rate in rates_hz:
        n = max(20, int(rate * seconds))
        streams = {f"s{i}": white_pose_stream(n, dt_s=1.0 / rate, seed=i)[0] for i in range(targets)}
        t0, c_est, c_py = time.perf_counter(), proc_cpu_s(est_pid), time.process_time()
        try:
            runs = b.run_many({t: (s, setup) for t, s in streams.items()}, pace="realtime", rate_hz=rate, timeout_s=120)
        except bus.BusError as e:
            results.append({"rate_hz": rate, "ok": False, "error": str(e)})
            break
        wall = time.perf_counter() - t0
        cpu = {"estimator_cpu_share": (proc_cpu_s(est_pid) - c_est) / wall, "simulator_cpu_share": (time.process_time() - c_py) / wall}
        lat = np.concatenate([r.latency_s("ukf") for r in runs.values()])
        lost = sum(r.status["lost"] + r.status["missing"] for r in runs.values())
        answered = sum(len(r.tracks["ukf"].seq) for r in runs.values())
        p99_ms = float(np.percentile(lat, 99) * 1e3)
        ok = lost == 0 and answered == n * targets and p99_ms < 20.0
        results.append({"rate_hz": rate, "aggregate_hz": rate * targets, "ok": ok, "lost": lost, "answered": answered, "sent": n * targets, "p99_ms": p99_ms, "wall_s": wall, **cpu})
        if ok:
            best = rate
        else:
            break
    # Flow-controlled: as fast as the estimator answers.
    n = max(200, int(20000 / targets))
    streams = {f"f{i}": white_pose_stream(n, seed=100 + i)[0] for i in range(targets)}
    t0 = time.perf_counter()
    runs = b.run_many({t: (s, setup) for t, s in streams.items()}, pace="flow", window=16, timeout_s=120)
    wall = time.perf_counter() - t0
    lost = sum(r.status["lost"] + r.status["missing"] for r in runs.values())
    flow = {"poses": n * targets, "wall_s": wall, "aggregate_hz": n * targets / wall, "lost": lost}
    return {"targets": targets, "ladder": results, "best_open_loop_hz_per_target": best, "best_open_loop_hz_aggregate": best * targets, "flow": flow}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", type=Path, help="write the results as JSON here")
    args = ap.parse_args()
    import tempfile

    log_dir = Path(tempfile.mkdtemp(prefix="bench_bus_"))
    ep = bus.tcp_endpoint()
    results: dict = {"machine": machine_description()}
    with bus.EstimatorProcess(listen=[ep], log_path=log_dir / "estimator.log", extra_args=["--log", "warn"]) as est:
        pong = Pong(log_dir)
        try:
            with bus.Bus(connect=[ep]) as b:
                b.wait_for_estimator()
                b.run("warm", white_pose_stream(200)[0], default_setup())  # warm up both paths
                pong.run(200, 1000.0, base=999_000_000)
                secs = 2.0 if args.quick else 10.0
                results["latency"] = [latency(b, pong, 100.0, secs, 2 if args.quick else 4), latency(b, pong, 1000.0, secs / 2, 2 if args.quick else 4)]
                ladder1 = [500, 1000, 2000, 3000, 4000, 5000, 6000, 8000, 10000]
                ladder50 = [10, 20, 40, 60, 80, 100, 120, 150, 200]
                s = 1.0 if args.quick else 3.0
                results["throughput"] = [sustained(b, est.pid, 1, ladder1, s), sustained(b, est.pid, 50, ladder50, s)]
        finally:
            pong.close()
    print(f"machine: {results['machine']}")
    for r in results["latency"]:
        e, p = r["estimator"], r["bare"]
        print(
            f"{r['rate_hz']:6.0f} Hz  estimator p50 {e['p50_us']:7.0f} us  p99 {e['p99_us']:7.0f} us  max {e['max_us']:7.0f} us | "
            f"bare zenoh p50 {p['p50_us']:7.0f} us  p99 {p['p99_us']:7.0f} us  max {p['max_us']:7.0f} us | "
            f"p99 ratio {r['p99_ratio']:.2f}  (filters' compute p50 {r['compute']['p50_us']:.0f} us)"
        )
    for t in results["throughput"]:
        print(
            f"{t['targets']:3d} target(s): highest sustained open-loop rate {t['best_open_loop_hz_per_target']:.0f} Hz per target "
            f"({t['best_open_loop_hz_aggregate']:.0f} poses/s), flow-controlled {t['flow']['aggregate_hz']:.0f} poses/s, lost {t['flow']['lost']}"
        )
        for step in t["ladder"]:
            print(f"      {json.dumps(step)}")
    if args.out:
        args.out.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
