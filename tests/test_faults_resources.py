"""Bounded resources in the real estimator process: a flood of new target ids (each a pose
and a valid configuration) is refused past --max-targets and counted, a configuration past
the limit is answered at once, the warnings it causes stay within --log-warnings-per-s, and
a known target's run is unchanged meanwhile. (Junk that is no configuration takes no slot
at all: tests/test_bus_hostile.py.)"""

from __future__ import annotations

import os
import re
import signal
import threading
import time

import numpy as np
import pytest
import zenoh

import relnav
from relnav import _relnav as w
from relnav import bus
from bus_support import connected_bus, default_setup, running_estimator, white_pose_stream


@pytest.mark.slow
def test_a_flood_of_target_ids_is_refused_counted_and_logged_within_budget(tmp_path):
    n_ids = 3000
    budget = 20
    stream, _ = white_pose_stream(300, seed=41)
    setup = default_setup()
    with running_estimator(tmp_path, extra_args=["--max-targets", "4", "--log-warnings-per-s", str(budget)]) as (est, ep):
        t_start = time.monotonic()
        with connected_bus(ep) as b:
            first = b.run("t0", stream, setup)  # t0 now holds one of the 4 slots
            flooded = threading.Event()

            # blocking congestion control: every flood payload reaches the estimator (the
            # default for a put drops under load, and the count below must be exact)
            block = zenoh.CongestionControl.BLOCK

            def flood() -> None:
                for i in range(n_ids):
                    name = f"flood{i}"
                    b.session.put(f"relnav/{name}/camera/pose", w.wire_encode_camera_pose(name, 0, 0.01, stream.r_m[0], stream.q[0], stream.cov[0]),
                                  congestion_control=block)
                    b.session.put(f"relnav/{name}/control", setup.encode(name, 1), congestion_control=block)
                flooded.set()

            flooder = threading.Thread(target=flood, daemon=True)
            flooder.start()
            # The known target runs while the flood goes on, and is unchanged by it.
            during = b.run("t0", stream, setup)
            flooder.join(60)
            assert flooded.is_set(), "the flood did not finish"
            t0 = time.monotonic()
            with pytest.raises(bus.BusError, match="refused the configuration"):
                b.run("late", stream, setup, timeout_s=10)
            refused_after = time.monotonic() - t0
            after = b.run("t0", stream, setup)
        assert est.alive(), "the flood did not bring the estimator down"
        time.sleep(1.2)  # the suppressed warnings are summarised once their second is over
        os.kill(est.pid, signal.SIGTERM)
        assert est.wait(10) == 0
        elapsed = time.monotonic() - t_start
        log = est.log_text()

    for run in (during, after):
        st = run.status
        assert (st["received"], st["rejected"], st["lost"], st["missing"]) == (300, 0, 0, 0), st
        for f in ("mekf", "ukf"):
            assert np.array_equal(run.tracks[f].states, first.tracks[f].states), f"{f}: the flood changed a known target's estimates"
    assert refused_after < 3.0, f"a configuration past the limit is answered, not left to time out ({refused_after:.1f} s)"
    totals = re.search(r"estimator totals targets=(\d+) .*refused_targets=(\d+) .*warnings_suppressed=(\d+)", log)
    assert totals, log[-2000:]
    targets, refused, suppressed = (int(g) for g in totals.groups())
    # t0 (its slot kept between its runs, --linger-s) and the first three flood ids took
    # the 4 slots; the configuration of every other id was refused for want of a slot, and
    # so was the late one (sent once, or again every 0.5 s until its answer is in). The
    # flood's poses took no slot at all (nobody configured those targets when they came).
    assert targets == 4, f"the estimator kept {targets} targets, the limit is 4"
    want = (n_ids - 3) + 1
    assert want <= refused <= want + 4, f"refused {refused}, expected {want} (+ repeats of the late configuration)"
    lines = log.count("target slots are taken")
    assert 1 <= lines <= budget * (elapsed + 2), f"{lines} refusal lines in {elapsed:.1f} s, budget {budget}/s"
    assert suppressed >= refused - lines, f"the warnings not logged are counted ({suppressed})"
    summarised = sum(int(m) for m in re.findall(r"log budget: (\d+) similar warnings", log))
    assert 0 < summarised <= suppressed, f"the suppressed warnings are summarised ({summarised} of {suppressed})"
    ref = relnav.run_filter(
        "ukf", stream.t_s, stream.r_m, stream.q, stream.cov, setup.mass_kg, setup.inertia_kg_m2,
        setup.force_psd_n2_s, setup.torque_psd_n2m2_s, setup.p0, x0=setup.x0, t0_s=setup.t0_s,
    )
    assert np.array_equal(during.tracks["ukf"].states, ref["states"]), "the known target equals the in-process filter"
