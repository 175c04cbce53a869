"""Scenario files: TOML in, typed and validated objects out.

A scenario file has one table per subsystem (``[scenario]``, ``[body]``, ``[initial]``, ...).
Every key, its unit and its default is documented in ``docs/configuration.md``. Loading is
strict: an unknown key, a value of the wrong type, unit or shape, or a physically impossible
value raises :class:`ConfigError` with one message naming the file, the dotted key, the
value found and what was expected. Nothing is written while loading.

Overrides (``relnav run --set camera.rate_hz=30``) are applied to the raw tables before
validation, so they are checked exactly like values from the file.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from relnav import fiducials as _fid
from relnav import thrusters as _thr
from relnav.psd import psd3


from relnav.config_table import ConfigError as ConfigError  # re-exported: the error users catch
from relnav.config_table import Table
from relnav.dispersion import Dispersion, check_body


# ---------------------------------------------------------------------------------------
# Sections
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Body:
    """Mass properties of the target (about its centre of mass, body axes)."""

    mass_kg: float
    #: The inertia tensor as a matrix (the paper's eq. 10): off-diagonals are *minus* the
    #: products of inertia. Symmetric positive definite, triangle inequality holds.
    inertia_kg_m2: np.ndarray

    @staticmethod
    def read(t: Table) -> "Body":
        mass = t.number("mass_kg", 4.616, unit="kg", positive=True)
        inertia = t.array(
            "inertia_kg_m2",
            (3, 3),
            [[0.0230, 0.0, 0.0], [0.0, 0.0242, 0.0], [0.0, 0.0, 0.0214]],
            unit="kg m^2",
        )
        t.finish()
        if mass < MUJOCO_MIN_MASS_KG:
            raise t.fail("mass_kg", mass, f"a mass of at least {MUJOCO_MIN_MASS_KG:g} kg "
                         "(MuJoCo's mjMINVAL: its compiler refuses a lighter moving body)")
        check_inertia(inertia, t, "inertia_kg_m2")
        eig = np.linalg.eigvalsh(0.5 * (inertia + inertia.T))
        low = float(eig[0])
        if low < MUJOCO_MIN_INERTIA_KG_M2 + 1e-12 * float(eig[-1]):
            raise t.fail("inertia_kg_m2", inertia.tolist(), f"principal moments of at least {MUJOCO_MIN_INERTIA_KG_M2:g} "
                         f"kg m^2 (MuJoCo's mjEPS: its compiler refuses smaller ones; the smallest is {low:.6g})")
        return Body(mass, inertia)


#: MuJoCo's compiler refuses a moving body lighter than ``mjMINVAL`` (1e-15) and a full
#: inertia tensor whose smallest eigenvalue, as its own eigensolver finds it, is below
#: ``mjEPS`` (1e-14): checked here first, so the message names the key; the eigenvalue with
#: a margin of 1e-12 of the largest moment, for the two solvers' rounding
#: (tests/test_cli_preflight.py sweeps both limits).
MUJOCO_MIN_MASS_KG = 1e-15
MUJOCO_MIN_INERTIA_KG_M2 = 1e-14


def check_inertia(j: np.ndarray, t: Table, name: str) -> None:
    """Symmetric, positive definite and physically realisable (I1 + I2 >= I3)."""
    scale = float(np.max(np.abs(j)))
    if float(np.max(np.abs(j - j.T))) > 1e-9 * scale:
        raise t.fail(name, j.tolist(), "a symmetric matrix")
    eig = np.sort(np.linalg.eigvalsh(0.5 * (j + j.T)))
    if eig[0] <= 0:
        raise t.fail(name, j.tolist(), f"a positive definite matrix (eigenvalues {eig.tolist()})")
    if eig[0] + eig[1] < eig[2] * (1 - 1e-9):
        raise t.fail(
            name,
            j.tolist(),
            f"principal moments satisfying I1 + I2 >= I3 (got {eig.tolist()} kg m^2)",
        )


@dataclass(frozen=True)
class Initial:
    """Initial state of the target relative to the observer."""

    r_m: np.ndarray
    v_m_s: np.ndarray
    #: scalar-first ``[w, x, y, z]``, normalised on load
    q: np.ndarray
    omega_b_rad_s: np.ndarray

    @property
    def x0(self) -> np.ndarray:
        """The 13-element state ``[r, v, q, omega]``."""
        return np.concatenate([self.r_m, self.v_m_s, self.q, self.omega_b_rad_s])

    @staticmethod
    def read(t: Table) -> "Initial":
        r = t.array("r_m", (3,), [1.0, 0.0, 0.0], unit="m")
        v = t.array("v_m_s", (3,), [-0.1, 0.0, 0.0], unit="m/s")
        q = t.array("q", (4,), [0.0, 0.0, 0.0, 1.0])
        w = t.array("omega_b_rad_s", (3,), [0.1, -0.02, -0.0001], unit="rad/s")
        t.finish()
        n = float(np.linalg.norm(q))
        if abs(n - 1.0) > 1e-6:
            raise t.fail("q", q.tolist(), f"a unit quaternion [w, x, y, z] (norm is {n:.6g})")
        return Initial(r, v, q / n, w)


@dataclass(frozen=True)
class Timing:
    """Duration and truth step of a run."""

    duration_s: float
    dt_s: float

    @property
    def steps(self) -> int:
        return int(round(self.duration_s / self.dt_s))

    @staticmethod
    def read(t: Table) -> "Timing":
        duration = t.number("duration_s", 20.0, unit="s", positive=True)
        dt = t.number("dt_s", 0.01, unit="s", positive=True)
        n = duration / dt
        if abs(n - round(n)) > 1e-6 * max(1.0, n):
            raise t.fail("duration_s", duration, f"a whole number of steps of dt_s = {dt} s")
        return Timing(duration, dt)


@dataclass(frozen=True)
class Thrusters:
    """The target's thrusters and what they are commanded to do (``[thrusters]``).

    Geometry: the SPHERES layout of :mod:`relnav.thrusters` unless ``positions_m`` and
    ``directions`` are given. Commands: explicit ``[[thrusters.firing]]`` pulses and
    ``[[thrusters.manoeuvre]]`` wrench requests that the mixer turns into pulses; both are
    resolved at load time into :attr:`pulses`. Default: no firings.
    """

    geometry: _thr.ThrusterGeometry
    control_period_s: float
    firings: tuple[_thr.Firing, ...]
    manoeuvres: tuple[_thr.Manoeuvre, ...]
    #: every pulse the valves see: the explicit firings, then the mixer's pulses
    pulses: tuple[_thr.Firing, ...]
    #: (n,) valve opening/closing delay, s, and (n,) minimum impulse bit, N s, of the
    #: truth's valves (:func:`relnav.thrusters.actuated_on`); set only by ``[dispersion]``
    #: on a trial's truth, None: ideal valves
    valve_delay_s: np.ndarray | None = None
    min_impulse_bit_n_s: np.ndarray | None = None

    @staticmethod
    def read(t: Table, timing: Timing) -> "Thrusters":
        dt, end = timing.dt_s, timing.duration_s
        force = t.number("force_n", _thr.SPHERES_FORCE_N, unit="N", positive=True)
        custom = "positions_m" in t._data or "directions" in t._data
        if custom:
            for name in ("moment_arm_m", "nozzle_axial_offset_m"):
                if name in t._data:
                    raise t.fail(name, t._data[name], "no value when positions_m and directions are given "
                                 "(it only shapes the default SPHERES layout)")
            pos = t.array("positions_m", (-1, 3), unit="m")
            dirs = t.array("directions", (-1, 3))
            if pos.shape[0] == 0:
                raise t.fail("positions_m", pos.tolist(), "at least one thruster position")
            if dirs.shape != pos.shape:
                raise t.fail("directions", dirs.tolist(), f"a {pos.shape[0]} x 3 array (one per position)")
            norms = np.linalg.norm(dirs, axis=1)
            bad = np.flatnonzero(np.abs(norms - 1.0) > 1e-6)
            if bad.size:
                raise t.fail("directions", dirs.tolist(), f"unit vectors (row {int(bad[0])} has norm {norms[bad[0]]:.6g})")
            geometry = _thr.ThrusterGeometry(pos, dirs / norms[:, None], np.full(pos.shape[0], force))
        else:
            arm = t.number("moment_arm_m", _thr.SPHERES_MOMENT_ARM_M, unit="m", positive=True)
            axial = t.number("nozzle_axial_offset_m", _thr.SPHERES_NOZZLE_AXIAL_OFFSET_M, unit="m", min=0.0)
            geometry = _thr.spheres_geometry(force, arm, axial)
        period = t.number("control_period_s", 0.1, unit="s", positive=True)
        if _thr.step_index(period, dt) is None:
            raise t.fail("control_period_s", period, f"a whole number of steps of dt_s = {dt} s")

        def interval(ft: Table) -> tuple[float, float]:
            start = ft.number("start_s", unit="s", min=0.0)
            duration = ft.number("duration_s", unit="s", positive=True)
            for name, v in (("start_s", start), ("duration_s", duration)):
                if _thr.step_index(v, dt) is None:
                    raise ft.fail(name, v, f"a whole number of steps of dt_s = {dt} s")
            if start + duration > end * (1 + 1e-12):
                raise ft.fail("duration_s", duration, f"a firing that ends by the end of the run "
                              f"(start_s {start} + duration_s must be <= {end} s)")
            return start, duration

        firings = []
        for ft in t.tables("firing"):
            which = ft.array("thrusters", (-1,))
            ok = which.size > 0 and np.all(which == np.round(which)) and np.all((which >= 0) & (which < geometry.count))
            if not ok:
                shown = [int(v) if v == int(v) else v for v in which.tolist()]
                raise ft.fail("thrusters", shown,
                              f"a non-empty list of thruster indices 0..{geometry.count - 1}")
            start, duration = interval(ft)
            ft.finish()
            firings.append(_thr.Firing(tuple(int(i) for i in which), start, duration))

        manoeuvres: list[_thr.Manoeuvre] = []
        pulses = list(firings)
        for mt in t.tables("manoeuvre"):
            start, duration = interval(mt)
            f_b = mt.array("force_body_n", (3,), [0.0, 0.0, 0.0], unit="N")
            tau_b = mt.array("torque_body_nm", (3,), [0.0, 0.0, 0.0], unit="N m")
            mt.finish()
            m = _thr.Manoeuvre(start, duration, f_b, tau_b)
            for other_i, other in enumerate(manoeuvres):
                if start < other.start_s + other.duration_s - 1e-12 and other.start_s < start + duration - 1e-12:
                    raise mt.fail("start_s", start, f"a manoeuvre that does not overlap "
                                  f"{t.key('manoeuvre')}[{other_i}] ({other.start_s} s + {other.duration_s} s)")
            try:
                pulses.extend(_thr.manoeuvre_pulses(geometry, m, period, dt))
            except _thr.MixerError as e:
                raise mt.fail("torque_body_nm" if np.any(tau_b) else "force_body_n",
                              (tau_b if np.any(tau_b) else f_b).tolist(), f"a wrench the thrusters can produce: {e}") from None
            manoeuvres.append(m)
        t.finish()
        return Thrusters(geometry, period, tuple(firings), tuple(manoeuvres), tuple(pulses))


@dataclass(frozen=True)
class Disturbance:
    """Air drafts (the paper's section 7.1, eqs. 62-64): white force and torque noise of
    intensities ``Wc1 = diag(force_intensity_n2_s)`` and ``Wc2 = diag(torque_intensity_n2m2_s)``
    plus an optional steady draft, all in observer axes (``[disturbance]``).

    Held over a step of ``dt`` the white noise has standard deviation ``sqrt(W / dt)`` per
    axis, which gives the same velocity (rate) increment variance ``W dt / m^2`` per step as the
    continuous process. Defaults (the paper's values were lost in extraction): a draft force of
    1e-4 N rms correlated over about 0.5 s has a low-frequency intensity ``2 sigma^2 tau`` =
    1e-8 N^2 s; acting 0.1 m from the centre it gives 1e-10 N^2 m^2 s of torque.
    """

    enabled: bool
    #: diag(Wc1), N^2 s, observer axes
    force_intensity_n2_s: np.ndarray
    #: diag(Wc2), N^2 m^2 s, observer axes
    torque_intensity_n2m2_s: np.ndarray
    steady_force_obs_n: np.ndarray
    steady_torque_obs_nm: np.ndarray

    @staticmethod
    def read(t: Table) -> "Disturbance":
        enabled = t.boolean("enabled", True)
        wc1 = t.array("force_intensity_n2_s", (3,), [1e-8, 1e-8, 1e-8], unit="N^2 s", nonnegative=True)
        wc2 = t.array("torque_intensity_n2m2_s", (3,), [1e-10, 1e-10, 1e-10], unit="N^2 m^2 s", nonnegative=True)
        f0 = t.array("steady_force_obs_n", (3,), [0.0, 0.0, 0.0], unit="N")
        tau0 = t.array("steady_torque_obs_nm", (3,), [0.0, 0.0, 0.0], unit="N m")
        t.finish()
        return Disturbance(enabled, wc1, wc2, f0, tau0)

    @property
    def active(self) -> bool:
        """Whether any draft acts at all."""
        return self.enabled and any(
            bool(np.any(a)) for a in (self.force_intensity_n2_s, self.torque_intensity_n2m2_s,
                                      self.steady_force_obs_n, self.steady_torque_obs_nm)
        )


@dataclass(frozen=True)
class Camera:
    """The camera on the observer and the fiducials on the target (``[camera]``).

    Every key is optional; the defaults and the reasons for them are in
    ``docs/camera.md`` (summary in ``docs/configuration.md``). The fiducial layout is
    the SPHERES-like cube of :func:`relnav.fiducials.spheres_faces` unless
    ``[[camera.faces]]`` tables (``normal_b``, ``markers_b_m``) are given.
    """

    model: str
    rate_hz: float
    latency_s: float
    width_px: int
    height_px: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    #: camera centre in observer axes (m)
    position_obs_m: np.ndarray
    #: rotates camera-frame vectors (OpenCV: z forward, x right, y down) into observer axes
    q_obs_from_cam: np.ndarray
    pixel_sigma_px: float
    max_view_angle_deg: float
    min_markers_per_face: int
    refine: str
    covariance: str
    #: the frame of the reported attitude covariance: ``"observer"`` (line of sight /
    #: camera axes, what a real camera knows; the filters rotate it with their own predicted
    #: attitude) or ``"measured_body"`` (rotated into body axes with the noisy measured
    #: attitude: a noise-dependent artefact, kept for the decomposition)
    covariance_frame: str
    type1_rate: float
    type1_mode: str
    type1_variance_factor: float
    type2_rate: float
    white_sigma_position_m: float
    white_sigma_attitude_rad: float
    euler_baseline_m: float
    layout: _fid.FiducialLayout
    #: a fault for tests of the filters' recovery: images with ``start <= t_s < end`` report
    #: the attitude turned by 180 degrees about the optical axis (the pattern's markers
    #: taken for each other); None: no such fault
    flip_180_window_s: tuple[float, float] | None = None
    #: ``model = "student_t"``: the degrees of freedom ν > 2 of the pose error (issue 19)
    student_t_dof: float = 3.0
    #: a delivery delay uniform in ``[0, latency_jitter_s)`` on top of ``latency_s`` (s): a
    #: camera computer that is not real-time; images may arrive out of order (issue 18)
    latency_jitter_s: float = 0.0

    @property
    def camera_matrix(self) -> np.ndarray:
        """OpenCV's intrinsic matrix ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` (px)."""
        return np.array([[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px], [0.0, 0.0, 1.0]])

    @property
    def rot_obs_from_cam(self) -> np.ndarray:
        w, x, y, z = self.q_obs_from_cam
        return np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ])

    @property
    def mean_focal_px(self) -> float:
        return 0.5 * (self.fx_px + self.fy_px)

    @property
    def hfov_deg(self) -> float:
        """Horizontal field of view from the intrinsics (edge to edge of the image)."""
        return math.degrees(math.atan((self.cx_px + 0.5) / self.fx_px)
                            + math.atan((self.width_px - 0.5 - self.cx_px) / self.fx_px))

    @property
    def vfov_deg(self) -> float:
        return math.degrees(math.atan((self.cy_px + 0.5) / self.fy_px)
                            + math.atan((self.height_px - 0.5 - self.cy_px) / self.fy_px))

    @staticmethod
    def default() -> "Camera":
        return Camera.read(Table({}, "camera", "<defaults>"))

    @staticmethod
    def read(t: Table) -> "Camera":
        model = t.string("model", "fiducial", choices=("fiducial", "euler", "white", "student_t"))
        rate = t.number("rate_hz", 100.0, unit="Hz", positive=True)
        latency = t.number("latency_s", 0.0, unit="s", min=0.0)
        jitter = t.number("latency_jitter_s", 0.0, unit="s", min=0.0)
        width = t.integer("width_px", 640, min=2)
        height = t.integer("height_px", 480, min=2)
        fx = t.number("fx_px", 500.0, unit="px", positive=True)
        fy = t.number("fy_px", 500.0, unit="px", positive=True)
        cx = t.number("cx_px", (width - 1) / 2, unit="px")
        cy = t.number("cy_px", (height - 1) / 2, unit="px")
        if not -0.5 < cx < width - 0.5:
            raise t.fail("cx_px", cx, f"a principal point inside the image (-0.5 < cx_px < {width - 0.5})")
        if not -0.5 < cy < height - 0.5:
            raise t.fail("cy_px", cy, f"a principal point inside the image (-0.5 < cy_px < {height - 0.5})")
        pos = t.array("position_obs_m", (3,), [0.0, 0.0, 0.0], unit="m")
        # default: optical axis (camera z) along observer +x, image right (camera x) along
        # observer -y, image down (camera y) along observer -z
        q_oc = t.array("q_obs_from_cam", (4,), [0.5, -0.5, 0.5, -0.5])
        n = float(np.linalg.norm(q_oc))
        if abs(n - 1.0) > 1e-6:
            raise t.fail("q_obs_from_cam", q_oc.tolist(), f"a unit quaternion [w, x, y, z] (norm is {n:.6g})")
        sigma = t.number("pixel_sigma_px", 0.1, unit="px", min=0.0)
        view = t.number("max_view_angle_deg", 75.0, unit="deg", positive=True, max=90.0)
        min_markers = t.integer("min_markers_per_face", 4, min=4)
        refine = t.string("refine", "gauss_newton", choices=("gauss_newton", "opencv"))
        covariance = t.string("covariance", "pixel", choices=("pixel", "eta2", "max"))
        cov_frame = t.string("covariance_frame", "observer", choices=("observer", "measured_body"))
        type1_rate = t.number("type1_rate", 0.05, min=0.0, max=1.0)
        type1_mode = t.string("type1_mode", "variance", choices=("variance", "spurious"))
        type1_factor = t.number("type1_variance_factor", 5.0, min=1.0)
        type2_rate = t.number("type2_rate", 0.05, min=0.0, max=1.0)
        white_r = t.number("white_sigma_position_m", 0.002, unit="m", min=0.0)
        white_th = t.number("white_sigma_attitude_rad", 0.02, unit="rad", min=0.0)
        baseline = t.number("euler_baseline_m", 2 * _fid.SPHERES_MARKER_OFFSET_M, unit="m", positive=True)
        if "student_t_dof" in t._data and model != "student_t":
            raise t.fail("student_t_dof", t._data["student_t_dof"], "no value unless model = 'student_t'")
        dof = t.number("student_t_dof", 3.0)
        if not dof > 2.0:
            raise t.fail("student_t_dof", dof, "degrees of freedom > 2 (a finite covariance, which white_sigma_* give)")
        flip = None
        if "flip_180_window_s" in t._data:
            w = t.array("flip_180_window_s", (2,), unit="s")
            if not 0.0 <= w[0] < w[1]:
                raise t.fail("flip_180_window_s", w.tolist(), "[start, end] in s with 0 <= start < end")
            flip = (float(w[0]), float(w[1]))
        face_tables = t.tables("faces")
        faces = []
        for ft in face_tables:
            normal = ft.array("normal_b", (3,))
            markers = ft.array("markers_b_m", (-1, 3), unit="m")
            ft.finish()
            unit_normal, key, problem = _fid.check_face(normal, markers)
            if problem is not None:
                raise ft.fail(key, (markers if key == "markers_b_m" else normal).tolist(), problem)
            faces.append((unit_normal, markers))
        t.finish()
        layout = _fid.layout_from_faces(faces or _fid.spheres_faces())
        biggest = int(np.bincount(layout.face).max())
        if min_markers > biggest:
            raise t.fail("min_markers_per_face", min_markers, f"at most {biggest} (the most markers on any face)")
        if model != "fiducial":
            if covariance != "pixel":
                raise t.fail("covariance", covariance, f"'pixel' with model = {model!r} (no image is solved, "
                             "so there is no eta^2 to scale by)")
            if type1_mode != "variance":
                raise t.fail("type1_mode", type1_mode, f"'variance' with model = {model!r} (no markers to spoof)")
        return Camera(model, rate, latency, width, height, fx, fy, cx, cy, pos, q_oc / n, sigma, view,
                      min_markers, refine, covariance, cov_frame, type1_rate, type1_mode, type1_factor, type2_rate,
                      white_r, white_th, baseline, layout, flip, dof, jitter)


FILTER_KINDS = ("mekf", "ukf", "rmekf")
#: what ``[filter] kinds`` is when not given (the paper's two)
DEFAULT_FILTER_KINDS = ("mekf", "ukf")


@dataclass(frozen=True)
class Statistics:
    """How runs and campaigns are summarised (``[statistics]``, ``docs/configuration.md``)."""

    #: the steady-state tables use ``t >= from_s`` (default 5 s, or half a shorter run);
    #: every table is also given for the whole run
    from_s: float
    #: the bare propagator (dead reckoning) starts from the filters' initial estimate at the
    #: filters' first time (``"filter"``), or from the true initial state (``"truth"``: an
    #: oracle, labelled so in every table)
    propagator_start: str

    @staticmethod
    def read(t: Table, timing: Timing) -> "Statistics":
        # default: 5 s, or half a shorter run
        from_s = t.number("from_s", min(5.0, timing.duration_s / 2), unit="s", min=0.0)
        if from_s >= timing.duration_s:
            raise t.fail("from_s", from_s, f"a time before the end of the run (< scenario.duration_s = {timing.duration_s} s)")
        start = t.string("propagator_start", "filter", choices=("filter", "truth"))
        t.finish()
        return Statistics(from_s, start)


@dataclass(frozen=True)
class FilterSettings:
    """The estimators' settings (``[filter]``; ``docs/configuration.md``, ``docs/filters.md``).

    The process noise the filters assume is either given (``force_psd_n2_s``,
    ``torque_psd_n2m2_s``) or a multiple of the truth's ``[disturbance]`` intensities
    (``force_psd_scale``, ``torque_psd_scale``; the paper's second noise study used 2).
    """

    #: which filters to run
    kinds: tuple[str, ...]
    #: ``"measurement"`` (r, q from the first measurement, v = 0, omega = ``init_omega_b_rad_s``)
    #: or ``"truth"`` (the scenario's ``[initial]`` state)
    init: str
    init_omega_b_rad_s: np.ndarray
    #: 1-sigma of P0 per error group, per axis
    p0_sigma_r_m: np.ndarray
    p0_sigma_v_m_s: np.ndarray
    p0_sigma_theta_rad: np.ndarray
    p0_sigma_omega_rad_s: np.ndarray
    #: explicit diag(Wc1) (N^2 s, observer axes), or None: ``force_psd_scale`` x the truth's
    force_psd_n2_s: np.ndarray | None
    #: explicit diag(Wc2) (N^2 m^2 s, body axes), or None: ``torque_psd_scale`` x the truth's
    torque_psd_n2m2_s: np.ndarray | None
    force_psd_scale: float
    torque_psd_scale: float
    #: chi-square gate probability on the NIS (6 dof), None: no gating (the paper)
    gate_probability: float | None
    #: the filters use ``meas_cov_scale`` x the camera's reported R
    meas_cov_scale: float
    #: longest prediction substep, s
    max_dt_s: float
    #: the MEKF's mean prediction: ``"rk4"`` (the nonlinear dynamics, eqs. 6-9, by RK4) or
    #: ``"first_order"`` (the paper's eq. 30, ``x_k = A_d x_{k-1}``: a replication choice)
    mekf_mean_propagation: str = "rk4"
    #: the robust MEKF's Student-t degrees of freedom ν > 0 (> 2 with
    #: ``rmekf_r_is_covariance``: R is the noise's covariance, not its scale), iteration cap
    #: (1-100) and tolerance on the relative change of E[λ] (docs/filters.md); the other
    #: filters ignore them
    rmekf_dof: float = 20.0
    rmekf_r_is_covariance: bool = False
    rmekf_max_iterations: int = 10
    rmekf_tolerance: float = 1e-3
    #: the robust MEKF's noise model: ``"student_t"`` (ν = ``rmekf_dof``) or ``"mixture"``,
    #: an ordinary image N(0, R) or, with prior probability ``rmekf_outlier_rate`` in [0, 1),
    #: an outlier of ``rmekf_outlier_factor`` (> 1) times its variance (the camera's Type I
    #: rate and variance factor match it; docs/filters.md)
    rmekf_noise: str = "student_t"
    rmekf_outlier_rate: float = 0.05
    rmekf_outlier_factor: float = 5.0
    #: what the filters (and the bare propagator) know of the thrust: ``"commanded"`` (the
    #: commanded valve schedule through the nominal ``[thrusters]`` geometry and forces: what
    #: a flight filter has) or ``"applied"`` (what MuJoCo applied, dispersions included: an
    #: oracle). The same numbers when nothing is dispersed.
    actuator_knowledge: str = "commanded"
    #: the mass and inertia the filters assume; None: the nominal ``[body]``
    mass_kg: float | None = None
    inertia_kg_m2: np.ndarray | None = None
    #: further scales of R's position and attitude blocks (``R -> D R D``, ``D = diag(√s_r
    #: I3, √s_θ I3)``, on top of ``meas_cov_scale``): what ``relnav tune`` estimates
    meas_cov_scale_position: float = 1.0
    meas_cov_scale_attitude: float = 1.0

    @staticmethod
    def default() -> "FilterSettings":
        return FilterSettings.read(Table({}, "filter", "<defaults>"))

    @staticmethod
    def read(t: Table) -> "FilterSettings":
        kinds_raw = t._take("kinds", list(DEFAULT_FILTER_KINDS))
        if (not isinstance(kinds_raw, list) or not kinds_raw
                or any(k not in FILTER_KINDS for k in kinds_raw) or len(set(kinds_raw)) != len(kinds_raw)):
            raise t.fail("kinds", kinds_raw, "a non-empty list of distinct filter names from 'mekf', 'ukf', 'rmekf'")
        init = t.string("init", "measurement", choices=("measurement", "truth"))
        w0 = t.array("init_omega_b_rad_s", (3,), [0.0, 0.0, 0.0], unit="rad/s")
        sig = {}
        for name, default, unit in (("p0_sigma_r_m", 0.01, "m"), ("p0_sigma_v_m_s", 0.2, "m/s"),
                                    ("p0_sigma_theta_rad", 0.05, "rad"), ("p0_sigma_omega_rad_s", 0.3, "rad/s")):
            sig[name] = _positive3(t, name, default, unit)
        f_psd = _optional_psd3(t, "force_psd_n2_s", "N^2 s")
        tau_psd = _optional_psd3(t, "torque_psd_n2m2_s", "N^2 m^2 s")
        for explicit, scale_key in ((f_psd, "force_psd_scale"), (tau_psd, "torque_psd_scale")):
            if explicit is not None and scale_key in t._data:
                raise t.fail(scale_key, t._data[scale_key], "no scale when the PSD itself is given")
        f_scale = t.number("force_psd_scale", 1.0, min=0.0)
        tau_scale = t.number("torque_psd_scale", 1.0, min=0.0)
        gate = None
        if "gate_probability" in t._data:
            gate = t.number("gate_probability", unit="")
            if not 0.0 < gate < 1.0:
                raise t.fail("gate_probability", gate, "a probability strictly between 0 and 1 (omit the key for no gating)")
        meas_scale = t.number("meas_cov_scale", 1.0, positive=True)
        max_dt = t.number("max_dt_s", 0.01, unit="s", positive=True)
        mean_prop = t.string("mekf_mean_propagation", "rk4", choices=("rk4", "first_order"))
        r_is_cov = t.boolean("rmekf_r_is_covariance", False)
        dof = t.number("rmekf_dof", 20.0, positive=True)
        if r_is_cov and not dof > 2.0:
            raise t.fail("rmekf_dof", dof, "degrees of freedom > 2 with rmekf_r_is_covariance = true (a finite covariance)")
        iters = t.integer("rmekf_max_iterations", 10, min=1)
        if iters > 100:
            raise t.fail("rmekf_max_iterations", iters, "an integer from 1 to 100")
        tol = t.number("rmekf_tolerance", 1e-3)
        if not 0.0 < tol < 1.0:
            raise t.fail("rmekf_tolerance", tol, "a number strictly between 0 and 1")
        noise = t.string("rmekf_noise", "student_t", choices=("student_t", "mixture"))
        rate = t.number("rmekf_outlier_rate", 0.05, unit="")
        if not 0.0 <= rate < 1.0:
            raise t.fail("rmekf_outlier_rate", rate, "a probability in [0, 1)")
        factor = t.number("rmekf_outlier_factor", 5.0, unit="")
        if not (math.isfinite(factor) and factor > 1.0):
            raise t.fail("rmekf_outlier_factor", factor, "a finite variance factor > 1")
        knowledge = t.string("actuator_knowledge", "commanded", choices=("commanded", "applied"))
        f_mass = None
        if "mass_kg" in t._data:
            f_mass = t.number("mass_kg", unit="kg", positive=True)
        f_inertia = None
        if "inertia_kg_m2" in t._data:
            f_inertia = t.array("inertia_kg_m2", (3, 3), unit="kg m^2")
            check_inertia(f_inertia, t, "inertia_kg_m2")
        s_pos = t.number("meas_cov_scale_position", 1.0, positive=True)
        s_att = t.number("meas_cov_scale_attitude", 1.0, positive=True)
        t.finish()
        return FilterSettings(tuple(kinds_raw), init, w0, sig["p0_sigma_r_m"], sig["p0_sigma_v_m_s"],
                              sig["p0_sigma_theta_rad"], sig["p0_sigma_omega_rad_s"], f_psd, tau_psd,
                              f_scale, tau_scale, gate, meas_scale, max_dt, mean_prop, dof, r_is_cov, iters, tol,
                              noise, rate, factor, knowledge, f_mass, f_inertia, s_pos, s_att)

    def meas_cov_factors(self) -> np.ndarray:
        """(6, 6) elementwise factors of the camera's R: ``meas_cov_scale · d dᵀ``, ``d = [√s_r
        (3), √s_θ (3)]`` (the per-block scales)."""
        d = np.sqrt(np.array([self.meas_cov_scale_position] * 3 + [self.meas_cov_scale_attitude] * 3))
        return self.meas_cov_scale * np.outer(d, d)

    def p0(self) -> np.ndarray:
        """P0 (12, 12), diagonal, on ``[dr, dv, dtheta, domega]``."""
        s = np.concatenate([self.p0_sigma_r_m, self.p0_sigma_v_m_s, self.p0_sigma_theta_rad, self.p0_sigma_omega_rad_s])
        return np.diag(s**2)

    def psds(self, disturbance: "Disturbance") -> tuple[np.ndarray, np.ndarray]:
        """``(force_psd_n2_s, torque_psd_n2m2_s)`` (3, 3) for the filters, given the truth's drafts.

        The truth's torque intensity is in observer axes, the filters' in body axes: the same
        matrix when it is isotropic (the default); give ``torque_psd_n2m2_s`` otherwise.
        The PSDs are what the config says whether or not the truth's drafts are on
        (``[disturbance] enabled`` switches the truth only): a filter told Q = 0 becomes
        over-confident and, in finite arithmetic, fails its covariance health check.
        """
        f = self.force_psd_n2_s if self.force_psd_n2_s is not None else (
            self.force_psd_scale * disturbance.force_intensity_n2_s)
        tau = self.torque_psd_n2m2_s if self.torque_psd_n2m2_s is not None else (
            self.torque_psd_scale * disturbance.torque_intensity_n2m2_s)
        return psd3("force_psd_n2_s", f), psd3("torque_psd_n2m2_s", tau)


def _positive3(t: Table, name: str, default: float, unit: str) -> np.ndarray:
    """A positive number (the same on every axis) or a 3-element array of positive numbers."""
    value = t._data.get(name, default)
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        v = t.number(name, default, unit=unit, positive=True)
        return np.full(3, v)
    arr = t.array(name, (3,), unit=unit)
    if np.any(arr <= 0):
        raise t.fail(name, arr.tolist(), f"a positive number or 3 positive numbers in {unit}")
    return arr


def _optional_psd3(t: Table, name: str, unit: str) -> np.ndarray | None:
    """An optional non-negative number (isotropic) or 3-element diagonal."""
    if name not in t._data:
        return None
    value = t._data[name]
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return np.full(3, t.number(name, unit=unit, min=0.0))
    return t.array(name, (3,), unit=unit, nonnegative=True)


@dataclass(frozen=True)
class Scenario:
    """A validated scenario. Built by :func:`load_scenario`."""

    name: str
    description: str
    source: str
    timing: Timing
    body: Body
    initial: Initial
    thrusters: Thrusters
    disturbance: Disturbance
    #: the raw tables after overrides, for provenance (written next to results)
    raw: dict[str, Any] = field(repr=False, compare=False)
    #: the camera and the target's fiducials (``[camera]``, all keys optional)
    camera: Camera = field(default_factory=lambda: Camera.default())
    #: the estimators (``[filter]``, all keys optional)
    filter: FilterSettings = field(default_factory=lambda: FilterSettings.default())
    #: the summaries (``[statistics]``, all keys optional)
    statistics: Statistics = field(default_factory=lambda: Statistics(5.0, "filter"))
    #: how each trial's truth departs from this nominal scenario (``[dispersion]``,
    #: :mod:`relnav.dispersion`); empty: none
    dispersion: Dispersion = field(default_factory=lambda: Dispersion.none())

    def filter_body(self) -> tuple[float, np.ndarray]:
        """``(mass_kg, inertia_kg_m2)`` the filters assume: ``[filter]``'s, else the nominal
        ``[body]`` (never a trial's dispersed truth)."""
        fs = self.filter
        mass = fs.mass_kg if fs.mass_kg is not None else self.body.mass_kg
        inertia = fs.inertia_kg_m2 if fs.inertia_kg_m2 is not None else self.body.inertia_kg_m2
        return mass, inertia


def apply_overrides(raw: dict[str, Any], overrides: Mapping[str, Any] | None, source: str) -> dict[str, Any]:
    """Set dotted keys (``"camera.rate_hz"``) in a copy of the raw tables.

    String values are parsed as TOML values first (so ``"30"`` is an integer and
    ``"[1, 0, 0]"`` an array), which is what ``--set key=value`` gives.
    """
    out = _deep_copy(raw)
    for dotted, value in (overrides or {}).items():
        parts = dotted.split(".")
        if not all(parts):
            raise ConfigError(f"{source}: override key {dotted!r} is not a dotted key like 'camera.rate_hz'")
        if isinstance(value, str):
            value = parse_toml_value(value, dotted, source)
        node = out
        for p in parts[:-1]:
            nxt = node.setdefault(p, {})
            if not isinstance(nxt, dict):
                raise ConfigError(f"{source}: override {dotted!r}: {p!r} is not a table")
            node = nxt
        node[parts[-1]] = value
    return out


def parse_toml_value(text: str, key: str, source: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        # a bare word is taken as a string: --set camera.model=white
        if text and all(c.isalnum() or c in "_-" for c in text):
            return text
        raise ConfigError(f"{source}: override {key}={text!r} is not a TOML value") from None


def _deep_copy(d: Any) -> Any:
    if isinstance(d, dict):
        return {k: _deep_copy(v) for k, v in d.items()}
    if isinstance(d, list):
        return [_deep_copy(v) for v in d]
    return d


def load_scenario(path: str | Path, overrides: Mapping[str, Any] | None = None) -> Scenario:
    """Load and validate a scenario file; ``overrides`` maps dotted keys to values."""
    p = Path(path)
    source = str(p)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{source}: no such scenario file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"{source}: cannot read: {e}") from None
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{source}: not valid TOML: {e}") from None
    return scenario_from_dict(raw, source=source, overrides=overrides)


def scenario_from_dict(
    raw: Mapping[str, Any], *, source: str = "<dict>", overrides: Mapping[str, Any] | None = None
) -> Scenario:
    data = apply_overrides(dict(raw), overrides, source)
    top = Table(data, "", source)
    head = top.table("scenario")
    name = head.string("name", Path(source).stem)
    description = head.string("description", "")
    timing = Timing.read(head)
    head.finish()
    body = Body.read(top.table("body"))
    initial = Initial.read(top.table("initial"))
    thrusters = Thrusters.read(top.table("thrusters"), timing)
    disturbance = Disturbance.read(top.table("disturbance"))
    camera = Camera.read(top.table("camera"))
    filter_settings = FilterSettings.read(top.table("filter"))
    statistics = Statistics.read(top.table("statistics"), timing)
    dispersion = Dispersion.read(top.table("dispersion"), thrusters.geometry.count)
    top.finish()
    sc = Scenario(
        name=name,
        description=description,
        source=source,
        timing=timing,
        body=body,
        initial=initial,
        thrusters=thrusters,
        disturbance=disturbance,
        raw=data,
        camera=camera,
        filter=filter_settings,
        statistics=statistics,
    )
    if dispersion.active:
        check_body(dispersion, body.mass_kg, body.inertia_kg_m2, source, MUJOCO_MIN_MASS_KG, MUJOCO_MIN_INERTIA_KG_M2)
        sc = replace(sc, dispersion=dispersion)
    return sc
