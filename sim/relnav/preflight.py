"""The preflight: every problem of a scenario found before any work starts.

``relnav run``, ``montecarlo``, ``replay``, ``propagate`` and ``mjcf`` validate the scenario
(:mod:`relnav.scenario`: types, units, ranges) and then call these checks, which look at the
scenario as a whole, with arithmetic only (nothing of the size of the run is built):

* **grids**: the camera takes an image every ``1 / camera.rate_hz`` starting at ``t = 0``,
  and every image time must be a truth sample (:func:`relnav.camera.image_indices`, whose
  rule and tolerance are mirrored here): a rate above the truth rate ``1 / dt_s`` or one
  whose period is not a whole number of truth steps is refused with the first image time
  that misses, before a single image time is built;
* **filter substeps**: a prediction over the time between two images is cut into substeps
  of at most ``filter.max_dt_s``; relnav-core refuses one prediction of more than
  :data:`MAX_SUBSTEPS` substeps (``filter::MAX_SUBSTEPS``), so such a scenario is refused
  here, and the total enters the time estimate (``filter.max_dt_s = 1e-9`` is refused as a
  run of many hours, not run);
* **physical sanity**: the body rate bounds the rotation per integration step; RK4 (MuJoCo
  and the filters) is meant for well under a radian a step: above :data:`ROTATION_REFUSE_RAD`
  the scenario is refused, above :data:`ROTATION_WARN_RAD` it is run with a warning. The
  bound on ``|omega|`` is that of torque-free motion (energy: ``|omega| <= |omega_0|
  sqrt(I_max / I_min)``) plus what the thrusters and the steady drafts can add
  (``sum |tau| t / I_min``) plus five standard deviations of the white drafts;
* **MuJoCo's compiler**: the model is compiled (milliseconds), so a scenario MuJoCo refuses
  is one line here and not a traceback later (``Body`` already refuses the masses and
  inertias below MuJoCo's limits with the key's name);
* **memory and time**: the run's peak resident memory and wall time are estimated from
  the step, image and substep counts with constants measured by
  ``benchmarks/bench_memory.py`` on the 2-vCPU machine (below); above
  :data:`MEMORY_REFUSE_FRACTION` of ``MemAvailable`` (``/proc/meminfo``) the command is
  refused, above :data:`MEMORY_WARN_FRACTION` it warns; an estimate over the time limit
  (``--time-limit-h``, default :data:`DEFAULT_TIME_LIMIT_H`) is refused, one over
  :data:`TIME_WARN_S` warns.

Refusals raise :class:`PreflightError` (a :class:`~relnav.scenario.ConfigError`: one line,
exit 2, naming the key and the number); warnings are returned for the caller to log.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from relnav.scenario import ConfigError

if TYPE_CHECKING:
    from relnav.replay import LogInfo
    from relnav.scenario import Scenario

#: relnav-core's ``filter::MAX_SUBSTEPS``: the most substeps one prediction may take.
MAX_SUBSTEPS = 10_000_000
#: :data:`relnav.camera.TIME_MATCH_TOL`: an image time may miss a truth sample by this
#: fraction of the image period.
TIME_MATCH_TOL = 1e-9
#: Rotation per integration step (rad) above which a scenario is refused / warned about.
ROTATION_REFUSE_RAD = 1.0
ROTATION_WARN_RAD = 0.2

#: Memory limits as fractions of MemAvailable.
MEMORY_REFUSE_FRACTION = 0.70
MEMORY_WARN_FRACTION = 0.35
#: Wall-time estimate above which a warning is printed, s.
TIME_WARN_S = 600.0
#: Default of ``--time-limit-h``.
DEFAULT_TIME_LIMIT_H = 12.0

# Measured constants (benchmarks/bench_memory.py; 2 vCPU Xeon KVM guest, 24 GiB). Peak RSS
# of a `relnav run` is about RUN_BASE_BYTES + RUN_BYTES_PER_STEP x truth steps (the slope
# between 1e4 and 1e5 steps was 9.5 kB with figures, 6.2 kB without; 274 MB at 1e3 steps):
# rounded up, so the estimate errs on the high side.
RUN_BASE_BYTES = 300e6
RUN_BYTES_PER_STEP = {True: 10_000.0, False: 6_500.0}
#: A fiducial image keeps its marker pixels and flags beside the pose.
IMAGE_BYTES = {"fiducial": 2_000.0, "euler": 300.0, "white": 300.0}
#: A Dask worker process before its first trial.
WORKER_BASE_BYTES = 250e6
#: The aggregate holds every trial's recorded steps (both filters, float32 and float64).
AGGREGATE_BYTES_PER_TRIAL_STEP = 500.0
#: A streamed replay holds its chunks, the figure envelopes and the imports; per row it
#: keeps nothing but the spooled copy on disk (measured: 205 MB at 1e4 rows, 222 MB at 1e6).
REPLAY_BASE_BYTES = 230e6
REPLAY_BYTES_PER_ROW = 16.0
#: Seconds per truth step (MuJoCo rollout, state conversion), per camera image and model
#: (fiducial: the 20 s paper scenario, where the target leaves the view at ~7 s), per filter
#: substep and per update, per replay row (scan, chunks, writing), and the figures of a run
#: (bench_memory.py --constants).
TRUTH_S_PER_STEP = 11e-6
CAMERA_S_PER_IMAGE = {"fiducial": 40e-6, "euler": 1.5e-6, "white": 0.5e-6, "student_t": 0.5e-6}
FILTER_S_PER_SUBSTEP = {"mekf": 0.75e-6, "ukf": 4.0e-6, "rmekf": 0.75e-6}
FILTER_S_PER_UPDATE = {"mekf": 1.2e-6, "ukf": 0.6e-6, "rmekf": 4.8e-6}
REPLAY_S_PER_ROW = 10e-6
FIGURES_S = 4.0
FIGURE_S_PER_ROW = 5e-5


class PreflightError(ConfigError):
    """The scenario would fail, or would take more memory or time than allowed (one line)."""


@dataclass(frozen=True)
class Estimate:
    """What a command is expected to need."""

    peak_bytes: float
    seconds: float
    #: what is estimated, for the messages ("a run of 2000 truth steps")
    what: str
    #: the part that takes the longest, with the key that sets it
    slowest: str = ""


@dataclass
class Preflight:
    """The outcome of a passed preflight: the estimate and the warnings to show."""

    estimate: Estimate
    warnings: list[str] = field(default_factory=list)


def _n(x: float) -> str:
    """A plain number for messages."""
    return f"{float(x):.6g}"


def _bytes(b: float) -> str:
    for unit, s in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6)):
        if b >= s:
            return f"{b / s:.3g} {unit}"
    return f"{b / 1e3:.3g} kB"


def _duration(s: float) -> str:
    if s >= 2 * 86400:
        return f"{s / 86400:.3g} days"
    if s >= 7200:
        return f"{s / 3600:.3g} h"
    if s >= 120:
        return f"{s / 60:.3g} min"
    return f"{s:.2g} s"


def mem_available_bytes() -> int | None:
    """``MemAvailable`` of ``/proc/meminfo`` (bytes), None where there is none."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


# ---------------------------------------------------------------------------------------
# Counting
# ---------------------------------------------------------------------------------------


def image_count(sc: "Scenario") -> int:
    """Images of a run (:func:`relnav.camera.image_indices`' count, computed the same way)."""
    period = 1.0 / sc.camera.rate_hz
    span = sc.timing.steps * sc.timing.dt_s
    return int(math.floor(span / period * (1 + 1e-12) + 1e-9)) + 1


def _steps_per_image(sc: "Scenario") -> int:
    return max(1, int(round(1.0 / (sc.camera.rate_hz * sc.timing.dt_s))))


def _substeps(span_s: float, max_dt_s: float) -> float:
    return max(1.0, math.ceil(span_s / max_dt_s - 1e-9))


def filter_substeps(sc: "Scenario") -> float:
    """Prediction substeps of one filter over a run: between two images ``k`` truth steps
    apart, each step's reported estimate is predicted from the last image (a copy of the
    filter) and the last one is the filter's own prediction: ``sum_{i=1..k} ceil(i dt /
    max_dt)`` substeps, about ``k (k + 1) / 2 * dt / max_dt + k / 2``."""
    k = _steps_per_image(sc)
    per_step = sc.timing.dt_s / sc.filter.max_dt_s
    per_interval = k * (k + 1) / 2 * per_step + k / 2
    return max(image_count(sc) - 1, 1) * per_interval


# ---------------------------------------------------------------------------------------
# Checks of the scenario itself
# ---------------------------------------------------------------------------------------


def check_camera_rate(sc: "Scenario") -> None:
    """The camera's images lie on the truth grid (module doc); arithmetic, no image times."""
    dt, rate = sc.timing.dt_s, sc.camera.rate_hz
    period = 1.0 / rate
    truth_rate = 1.0 / dt
    if period < dt * (1 - TIME_MATCH_TOL):
        raise PreflightError(f"{sc.source}: camera.rate_hz = {_n(rate)}: above the truth rate 1/dt_s = {_n(truth_rate)} Hz "
                             "(at most one image per truth step); lower camera.rate_hz or scenario.dt_s")
    if image_count(sc) < 2:
        return
    k = period / dt
    if abs(k - round(k)) > TIME_MATCH_TOL * k:
        j = round(k)
        raise PreflightError(f"{sc.source}: camera.rate_hz = {_n(rate)}: image time {period:.9g} s falls between truth "
                             f"samples (nearest {j * dt:.9g} s); the image period 1/rate_hz must be a whole number of "
                             f"truth steps of dt_s = {_n(dt)} s (rates {_n(truth_rate)}/n Hz)")


def check_image_times(sc: "Scenario", chunk: int = 1_000_000) -> None:
    """Every image time against the truth grid exactly as the camera computes them, in
    chunks (after :func:`check_camera_rate`, for the rounding of long runs)."""
    dt, period = sc.timing.dt_s, 1.0 / sc.camera.rate_hz
    steps, n = sc.timing.steps, image_count(sc)
    for a in range(0, n, chunk):
        wanted = np.arange(a, min(n, a + chunk)) * period
        j = np.clip(np.rint(wanted / dt), 0, steps)
        miss = np.abs(j * dt - wanted) > TIME_MATCH_TOL * period
        if np.any(miss):
            i = int(np.flatnonzero(miss)[0])
            raise PreflightError(f"{sc.source}: camera.rate_hz = {_n(sc.camera.rate_hz)}: image time {wanted[i]:.9g} s "
                                 f"falls between truth samples (nearest {j[i] * dt:.9g} s); the image period 1/rate_hz "
                                 "must be a whole number of truth steps")


def check_substeps(sc: "Scenario", longest_interval_s: float, what: str) -> None:
    """One prediction over ``longest_interval_s`` stays within relnav-core's limit."""
    n = _substeps(longest_interval_s, sc.filter.max_dt_s)
    if n > MAX_SUBSTEPS:
        raise PreflightError(f"{sc.source}: filter.max_dt_s = {_n(sc.filter.max_dt_s)} s: predicting over {what} "
                             f"({_n(longest_interval_s)} s) takes {_n(n)} substeps; the filters refuse more than "
                             f"{MAX_SUBSTEPS} in one prediction: raise filter.max_dt_s")


def max_body_rate_rad_s(sc: "Scenario") -> float:
    """An upper bound on ``|omega|`` over the run (module doc)."""
    j = sc.body.inertia_kg_m2
    eig = np.linalg.eigvalsh(0.5 * (j + j.T))
    i_min, i_max = float(eig[0]), float(eig[-1])
    w0 = float(np.linalg.norm(sc.initial.omega_b_rad_s))
    w = w0 * math.sqrt(i_max / i_min)
    geo = sc.thrusters.geometry
    tau = np.cross(geo.positions_m, geo.directions * geo.force_n[:, None])
    impulse = sum(float(np.linalg.norm(tau[list(p.thrusters)].sum(axis=0))) * p.duration_s for p in sc.thrusters.pulses)
    d = sc.disturbance
    duration = sc.timing.duration_s
    if d.enabled:
        impulse += float(np.linalg.norm(d.steady_torque_obs_nm)) * duration
        impulse += 5.0 * math.sqrt(3.0 * float(np.max(d.torque_intensity_n2m2_s)) * duration)
    return w + impulse / i_min


def check_rotation(sc: "Scenario", *, truth_step: bool = True, filter_substep_s: float | None = None) -> list[str]:
    """|omega| x step for the truth step and the filters' substep (module doc)."""
    w = max_body_rate_rad_s(sc)
    steps = [("truth step (scenario.dt_s)", sc.timing.dt_s)] if truth_step else []
    if filter_substep_s is not None:
        if steps and steps[0][1] == filter_substep_s:
            steps = [("truth step (scenario.dt_s) and filter substep (filter.max_dt_s)", filter_substep_s)]
        else:
            steps.append(("filter substep (filter.max_dt_s)", filter_substep_s))
    warnings = []
    for name, h in steps:
        theta = w * h
        text = (f"{sc.source}: |omega| up to {_n(w)} rad/s (initial.omega_b_rad_s, thrusters, drafts) turns the body "
                f"{_n(theta)} rad per {name} of {_n(h)} s")
        if theta > ROTATION_REFUSE_RAD:
            raise PreflightError(f"{text}; the integrators need well under 1 rad per step (refused above "
                                 f"{_n(ROTATION_REFUSE_RAD)}): lower the step or the spin")
        if theta > ROTATION_WARN_RAD:
            warnings.append(f"{text}; results lose accuracy above {_n(ROTATION_WARN_RAD)} rad per step")
    return warnings


def check_model(sc: "Scenario") -> None:
    """Compile the MuJoCo model: a model MuJoCo refuses is refused here in one line."""
    from relnav.mjcf import build_model

    try:
        build_model(sc)
    except ValueError as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        key = "body.inertia_kg_m2: " if "inertia" in first else "body.mass_kg: " if "mass" in first else ""
        raise PreflightError(f"{sc.source}: {key}MuJoCo refuses the model: {first}") from None


# ---------------------------------------------------------------------------------------
# Estimates
# ---------------------------------------------------------------------------------------


def estimate_run(sc: "Scenario", *, figures: bool = True) -> Estimate:
    """Peak memory and wall time of one run (module doc; constants above). The estimate's
    text names the part that takes the longest, with its key."""
    steps = sc.timing.steps + 1
    images = image_count(sc)
    model = sc.camera.model
    peak = RUN_BASE_BYTES + RUN_BYTES_PER_STEP[figures] * steps + IMAGE_BYTES.get(model, 2_000.0) * images
    sub = filter_substeps(sc)
    parts = {
        f"{sc.timing.steps} truth steps (scenario.duration_s / dt_s)": steps * TRUTH_S_PER_STEP,
        f"{images} images (camera.rate_hz, model {model})": images * CAMERA_S_PER_IMAGE.get(model, 2e-4),
        f"{_n(sub)} prediction substeps per filter (filter.max_dt_s = {_n(sc.filter.max_dt_s)} s)":
            sum(sub * FILTER_S_PER_SUBSTEP[k] + images * FILTER_S_PER_UPDATE[k] for k in sc.filter.kinds),
    }
    seconds = sum(parts.values()) + ((FIGURES_S + FIGURE_S_PER_ROW * steps) if figures else 0.0)
    return Estimate(peak, seconds, f"a run of {sc.timing.steps} truth steps", max(parts, key=lambda k: parts[k]))


def estimate_campaign(sc: "Scenario", trials: int, workers: int, *, figures: bool = True) -> Estimate:
    """A campaign: ``workers`` trial runs at once, then the aggregate in this process."""
    one = estimate_run(sc, figures=False)
    per_worker = WORKER_BASE_BYTES + (one.peak_bytes - RUN_BASE_BYTES)
    recorded = sc.timing.steps // 5 + 1
    aggregate = RUN_BASE_BYTES + AGGREGATE_BYTES_PER_TRIAL_STEP * trials * recorded + (one.peak_bytes - RUN_BASE_BYTES)
    peak = RUN_BASE_BYTES + workers * per_worker + aggregate
    seconds = math.ceil(trials / workers) * one.seconds + min(trials, 50) * one.seconds / 2 + (FIGURES_S if figures else 0)
    return Estimate(peak, seconds, f"{trials} trials of {sc.timing.steps} truth steps on {workers} worker(s)",
                    f"{trials} trials of {one.slowest}")


def estimate_replay(sc: "Scenario", rows: int, span_s: float, *, figures: bool = True) -> Estimate:
    """A streamed replay of ``rows`` log rows spanning ``span_s`` seconds."""
    peak = REPLAY_BASE_BYTES + REPLAY_BYTES_PER_ROW * rows
    seconds = rows * REPLAY_S_PER_ROW
    sub = max(span_s / sc.filter.max_dt_s, rows)
    for kind in sc.filter.kinds:
        seconds += sub * FILTER_S_PER_SUBSTEP[kind] + rows * FILTER_S_PER_UPDATE[kind]
    if figures:
        seconds += FIGURES_S
    return Estimate(peak, seconds, f"a replay of {rows} log rows",
                    f"{_n(sub)} prediction substeps per filter over {_n(span_s)} s (filter.max_dt_s = "
                    f"{_n(sc.filter.max_dt_s)} s)")


def check_budget(est: Estimate, *, time_limit_h: float = DEFAULT_TIME_LIMIT_H, mem_available: int | None = None,
                 source: str = "") -> list[str]:
    """Refuse above the memory or time limit, warn above the lower thresholds (module doc).

    ``mem_available`` defaults to ``MemAvailable`` now; ``time_limit_h`` 0 means no limit."""
    avail = mem_available_bytes() if mem_available is None else mem_available
    prefix = f"{source}: " if source else ""
    warnings = []
    if avail is not None and avail > 0:
        frac = est.peak_bytes / avail
        text = (f"{prefix}{est.what}: needs about {_bytes(est.peak_bytes)} of memory, {frac * 100:.0f} % of the "
                f"{_bytes(avail)} available")
        if frac > MEMORY_REFUSE_FRACTION:
            raise PreflightError(f"{text} (refused above {MEMORY_REFUSE_FRACTION * 100:.0f} %): shorten the run or "
                                 "split it")
        if frac > MEMORY_WARN_FRACTION:
            warnings.append(text)
    limit_s = time_limit_h * 3600.0
    text = f"{prefix}{est.what}: takes about {_duration(est.seconds)} here, mostly {est.slowest or 'its work'}"
    if limit_s > 0 and est.seconds > limit_s:
        raise PreflightError(f"{text}, over the limit of {_n(time_limit_h)} h (--time-limit-h to change it)")
    if est.seconds > TIME_WARN_S:
        warnings.append(text)
    return warnings


# ---------------------------------------------------------------------------------------
# The preflights of the commands
# ---------------------------------------------------------------------------------------


def _run_checks(sc: "Scenario") -> list[str]:
    check_camera_rate(sc)
    period = 1.0 / sc.camera.rate_hz
    check_substeps(sc, period, "the time between two images")
    return check_rotation(sc, filter_substep_s=min(sc.filter.max_dt_s, period))


def preflight_run(sc: "Scenario", *, figures: bool = True, time_limit_h: float = DEFAULT_TIME_LIMIT_H,
                  mem_available: int | None = None) -> Preflight:
    """Everything ``relnav run`` checks before it starts (module doc)."""
    warnings = _run_checks(sc)
    est = estimate_run(sc, figures=figures)
    warnings += check_budget(est, time_limit_h=time_limit_h, mem_available=mem_available, source=sc.source)
    check_image_times(sc)
    check_model(sc)
    return Preflight(est, warnings)


def preflight_campaign(sc: "Scenario", trials: int, workers: int, *, figures: bool = True,
                       time_limit_h: float = DEFAULT_TIME_LIMIT_H, mem_available: int | None = None) -> Preflight:
    """Everything ``relnav montecarlo`` checks before it starts a cluster."""
    warnings = _run_checks(sc)
    est = estimate_campaign(sc, trials, workers, figures=figures)
    warnings += check_budget(est, time_limit_h=time_limit_h, mem_available=mem_available, source=sc.source)
    check_image_times(sc)
    check_model(sc)
    return Preflight(est, warnings)


def preflight_propagate(sc: "Scenario", *, time_limit_h: float = DEFAULT_TIME_LIMIT_H,
                        mem_available: int | None = None) -> Preflight:
    """``relnav propagate``: the (steps + 1, 13) trajectory and |omega| dt."""
    warnings = check_rotation(sc)
    steps = sc.timing.steps + 1
    est = Estimate(RUN_BASE_BYTES / 2 + 13 * 8 * 3 * steps, steps * 1e-6, f"{sc.timing.steps} propagation steps")
    warnings += check_budget(est, time_limit_h=time_limit_h, mem_available=mem_available, source=sc.source)
    return Preflight(est, warnings)


def preflight_model(sc: "Scenario") -> None:
    """``relnav mjcf``: what MuJoCo would refuse."""
    check_model(sc)


#: A gap this many times the log's usual interval is reported (the filters coast over it).
GAP_WARN_FACTOR = 1000.0


def preflight_replay(sc: "Scenario", info: "LogInfo", *, figures: bool = True,
                     time_limit_h: float = DEFAULT_TIME_LIMIT_H, mem_available: int | None = None) -> Preflight:
    """``relnav replay`` after the scan of the log: its longest gap against the filters'
    substep limit, and the memory and time of the whole replay."""
    warnings = []
    gap, line = info.longest_gap_s, info.longest_gap_line
    n = _substeps(gap, sc.filter.max_dt_s) if gap > 0 else 0
    if n > MAX_SUBSTEPS:
        raise PreflightError(f"{info.path}: line {line}, column t_s: a gap of {_n(gap)} s (after "
                             f"{info.longest_gap_after_s:.9g} s) would take {_n(n)} prediction substeps of "
                             f"filter.max_dt_s = {_n(sc.filter.max_dt_s)} s; the filters refuse more than {MAX_SUBSTEPS} "
                             "(a broken time stamp? otherwise split the log at the gap or raise filter.max_dt_s)")
    typical = info.typical_interval_s
    if math.isfinite(typical) and typical > 0 and gap > GAP_WARN_FACTOR * typical:
        warnings.append(f"{info.path}: line {line}: a gap of {_n(gap)} s, {_n(gap / typical)} times the usual "
                        f"{_n(typical)} s between rows: the filters predict across it without measurements")
    est = estimate_replay(sc, info.rows, info.t_last_s - info.t_first_s, figures=figures)
    warnings += check_budget(est, time_limit_h=time_limit_h, mem_available=mem_available, source=str(info.path))
    return Preflight(est, warnings)
