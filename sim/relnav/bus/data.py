"""The inputs and outputs of a bus run: a target's filter configuration
(:class:`FilterSetup`), its poses (:class:`PoseStream`) and what came back (:class:`BusRun`)."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import numpy.typing as npt

from relnav import _relnav as _wire
from relnav.bus.common import FILTERS
from relnav.psd import psd3
from relnav.track import FilterTrack


@dataclasses.dataclass(frozen=True)
class FilterSetup:
    """The filter configuration of one target, as the estimator's ``Configure`` carries it
    (the same numbers the in-process filters take)."""

    mass_kg: float
    inertia_kg_m2: np.ndarray
    #: a number, a (3,) diagonal or a (3, 3) matrix (:mod:`relnav.psd`), N^2 s
    force_psd_n2_s: Any
    #: the same, N^2 m^2 s
    torque_psd_n2m2_s: Any
    x0: np.ndarray
    p0: np.ndarray
    #: time of ``x0`` (s), for ``init="given"``
    t0_s: float = 0.0
    #: ``"given"`` (start from ``x0`` at ``t0_s``) or ``"first_measurement"`` (position and
    #: attitude from the first pose, zero velocity, rate ``x0[10:13]``)
    init: str = "given"
    gate_probability: float | None = None
    max_substep_s: float = 0.01
    filters: tuple[str, ...] = FILTERS
    #: ``"rk4"`` or ``"first_order"`` (``relnav.run_filter(mekf_mean_propagation=...)``)
    mekf_mean_propagation: str = "rk4"
    #: the robust MEKF's settings (``relnav.run_filter(rmekf_dof=...)`` etc.)
    rmekf_dof: float = 20.0
    rmekf_r_is_covariance: bool = False
    rmekf_max_iterations: int = 10
    rmekf_tolerance: float = 1e-3
    #: the robust MEKF's noise model, ``"student_t"`` or ``"mixture"`` (with the next two;
    #: ``relnav.run_filter(rmekf_noise=...)``); all three are sent whatever the model
    rmekf_noise: str = "student_t"
    rmekf_outlier_rate: float = 0.05
    rmekf_outlier_factor: float = 5.0
    #: late poses: how many of the newest poses the estimator keeps to re-filter a late one
    #: from (0: none, a pose older than the newest is refused; docs/wire.md, "Late poses")
    history_len: int = 0

    def __post_init__(self) -> None:
        # a PSD of the wrong shape is an error here, not in the middle of a run
        psd3("force_psd_n2_s", self.force_psd_n2_s)
        psd3("torque_psd_n2m2_s", self.torque_psd_n2m2_s)

    def encode(self, target: str, run_id: int) -> bytes:
        return _wire.wire_encode_configure(
            target,
            run_id,
            float(self.mass_kg),
            np.asarray(self.inertia_kg_m2, dtype=float),
            psd3("force_psd_n2_s", self.force_psd_n2_s),
            psd3("torque_psd_n2m2_s", self.torque_psd_n2m2_s),
            np.asarray(self.x0, dtype=float),
            np.asarray(self.p0, dtype=float),
            t0_s=float(self.t0_s),
            init=self.init,
            filters=list(self.filters),
            gate_probability=self.gate_probability,
            max_substep_s=float(self.max_substep_s),
            mekf_mean_propagation=self.mekf_mean_propagation,
            rmekf_dof=float(self.rmekf_dof),
            rmekf_r_is_covariance=bool(self.rmekf_r_is_covariance),
            rmekf_max_iterations=int(self.rmekf_max_iterations),
            rmekf_tolerance=float(self.rmekf_tolerance),
            rmekf_noise=self.rmekf_noise,
            rmekf_outlier_rate=float(self.rmekf_outlier_rate),
            rmekf_outlier_factor=float(self.rmekf_outlier_factor),
            history_len=int(self.history_len),
        )


@dataclasses.dataclass
class PoseStream:
    """The poses of one target's run, one row per message (missed frames left out)."""

    t_s: np.ndarray  #: (n,) image times (s)
    r_m: np.ndarray  #: (n, 3) observer axes (m)
    q: np.ndarray  #: (n, 4) ``q_obs_from_body``, scalar first
    cov: np.ndarray  #: (n, 6, 6) on ``[r (m), dtheta (rad)]``
    force_body_n: np.ndarray | None = None  #: (n, 3) thrust held over the interval ending at each image
    torque_body_nm: np.ndarray | None = None  #: (n, 3)
    t_pub_s: np.ndarray | None = None  #: (n,) simulated publish times (s), for real-time pacing
    #: the axes of ``cov``'s attitude block: ``"body"`` (``q_true = q_meas ⊗ exp(dθ)``) or
    #: ``"observer"`` (``q_true = exp(dθ) ⊗ q_meas``; the filters rotate it with their
    #: predicted attitude), as ``relnav.run_filter(attitude_cov_frame=...)``
    attitude_cov_frame: str = "body"

    def __len__(self) -> int:
        return int(np.asarray(self.t_s).shape[0])

    def take(self, rows: np.ndarray) -> "PoseStream":
        """The poses ``rows`` in that order (e.g. delivery order, for late images)."""
        rows = np.asarray(rows, dtype=np.int64)

        def pick(a: np.ndarray | None) -> np.ndarray | None:
            return None if a is None else np.ascontiguousarray(np.asarray(a)[rows])

        t, r, q, c = (np.ascontiguousarray(np.asarray(a)[rows]) for a in (self.t_s, self.r_m, self.q, self.cov))
        return PoseStream(t, r, q, c, pick(self.force_body_n), pick(self.torque_body_nm), pick(self.t_pub_s),
                          self.attitude_cov_frame)

    def slice(self, start: int, stop: int | None = None) -> "PoseStream":
        """Rows ``start:stop`` (the poses a resumed run sends to a new estimator)."""

        def cut(a: np.ndarray) -> np.ndarray:
            return np.ascontiguousarray(np.asarray(a)[start:stop])

        def cut_optional(a: np.ndarray | None) -> np.ndarray | None:
            return None if a is None else cut(a)

        return PoseStream(cut(self.t_s), cut(self.r_m), cut(self.q), cut(self.cov), cut_optional(self.force_body_n),
                          cut_optional(self.torque_body_nm), cut_optional(self.t_pub_s), self.attitude_cov_frame)

    @classmethod
    def from_measurements(
        cls, meas: Any, force_body_n: np.ndarray | None = None, torque_body_nm: np.ndarray | None = None,
        attitude_cov_frame: str = "body",
    ) -> "PoseStream":
        """The valid rows of a :class:`relnav.Measurements` (inputs given per image, or None)."""
        v = np.asarray(meas.valid, dtype=bool)

        def pick(a: Any) -> np.ndarray:
            return np.ascontiguousarray(np.asarray(a, dtype=float)[v])

        def pick_optional(a: Any) -> np.ndarray | None:
            return None if a is None else pick(a)

        return cls(
            t_s=pick(meas.t_s),
            r_m=pick(meas.r_m),
            q=pick(meas.q),
            cov=pick(meas.cov),
            force_body_n=pick_optional(force_body_n),
            torque_body_nm=pick_optional(torque_body_nm),
            t_pub_s=pick_optional(getattr(meas, "t_pub_s", None)),
            attitude_cov_frame=attitude_cov_frame,
        )

    def encode(self, target: str) -> list[bytes]:
        """One camera-pose payload per row, sequence numbers 0, 1, ... (validated)."""

        def f64(a: np.ndarray) -> npt.NDArray[np.float64]:
            return np.ascontiguousarray(a, dtype=np.float64)

        def f64_optional(a: np.ndarray | None) -> npt.NDArray[np.float64] | None:
            return None if a is None else f64(a)

        return _wire.wire_encode_camera_poses(
            target, f64(self.t_s), f64(self.r_m), f64(self.q), f64(self.cov), f64_optional(self.force_body_n),
            f64_optional(self.torque_body_nm), attitude_cov_frame=self.attitude_cov_frame,
        )


@dataclasses.dataclass
class BusRun:
    """Everything one target's bus run produced.

    After a fault (``Bus(on_estimator_loss="wait"|"restart")``) some poses may have no
    estimate: ``tracks`` then hold the answered poses only (``seq`` is the pose's index in
    the stream), ``gaps`` say what happened and ``segments`` list the estimator runs the
    stream was split into (a replaced estimator starts a new one)."""

    target: str
    run_id: int
    tracks: dict[str, FilterTrack]
    #: the estimator's final status (counters; see docs/wire.md), summed over the segments,
    #: plus the bus's own account: ``unanswered`` (poses of the stream without every
    #: filter's estimate), ``gaps`` and ``segments``
    status: dict[str, Any]
    #: (n,) ``time.perf_counter_ns()`` just before each pose was put (0: never put)
    sent_ns: np.ndarray
    #: payloads put on the pose key (good and extra), all segments
    sent: int
    #: poses in the stream
    n_poses: int = -1
    #: one dict per outage (see ``docs/distributed.md``)
    gaps: list[dict[str, Any]] = dataclasses.field(default_factory=list)
    #: one dict per estimator run: ``run_id``, ``first_index``, ``init``, ``omega0_b_rad_s``,
    #: ``status`` (its final status, or None if that estimator died)
    segments: list[dict[str, Any]] = dataclasses.field(default_factory=list)
    #: per filter, ``tracks`` with each pose's row the last word on its image time (its
    #: latest revision, after late poses: docs/wire.md, "Late poses"); equal to ``tracks``
    #: when every pose came in time order
    revised: dict[str, FilterTrack] = dataclasses.field(default_factory=dict)

    def in_image_order(self, order: np.ndarray) -> "BusRun":
        """This run, whose poses were sent in delivery order (``order[j]``: the image index
        of the ``j``-th pose sent, a permutation), as if sent in image order: each filter's
        :attr:`revised` track with its rows and ``seq`` by image index (so that
        :meth:`as_run_filter` and :meth:`on_grid` read the estimate at every image time),
        ``sent_ns`` likewise."""
        order = np.asarray(order, dtype=np.int64)
        if order.shape != (self.n_poses,) or not np.array_equal(np.sort(order), np.arange(self.n_poses)):
            raise ValueError(f"order must be a permutation of the {self.n_poses} poses, got shape {order.shape}")
        tracks = {}
        for f, tr in self.revised.items():
            image = order[tr.bus_field("seq")]
            idx = np.argsort(image, kind="stable")
            cols: dict[str, Any] = {fl.name: (None if getattr(tr, fl.name) is None else getattr(tr, fl.name)[idx])
                                    for fl in dataclasses.fields(tr)}
            cols["seq"] = image[idx]
            tracks[f] = FilterTrack(**cols)
        sent_ns = np.zeros_like(self.sent_ns)
        sent_ns[order] = self.sent_ns
        return dataclasses.replace(self, tracks=tracks, revised=dict(tracks), sent_ns=sent_ns)

    def answered(self) -> np.ndarray:
        """(n,) bool: poses with an estimate from every filter."""
        n = self.n_poses if self.n_poses >= 0 else max((len(t) for t in self.tracks.values()), default=0)
        ok = np.ones(n, dtype=bool)
        for tr in self.tracks.values():
            have = np.zeros(n, dtype=bool)
            have[tr.bus_field("seq")] = True
            ok &= have
        return ok

    def as_run_filter(self, filter: str) -> FilterTrack:
        """One filter's track with one row per pose of the stream (``relnav.run_filter``'s
        rows; it also reads like that function's dict, ``track["states"]``): the
        initialising row of a ``first_measurement`` run has NIS NaN and ``updated`` False,
        as in-process; poses left unanswered by a fault hold NaN (``updated`` and
        ``accepted`` False)."""
        tr = self.tracks[filter]
        return tr.placed(tr.bus_field("seq"), self._n(filter))

    def on_grid(
        self,
        filter: str,
        setup: FilterSetup,
        rows: np.ndarray,
        t_s: np.ndarray,
        force_body_n: np.ndarray | None = None,
        torque_body_nm: np.ndarray | None = None,
    ) -> FilterTrack:
        """One filter's track on a time grid of which the poses are rows ``rows`` (one per
        pose of the stream), with every other row as ``relnav.run_filter(valid=...)`` makes
        it in-process: the prediction to that row's time (its inputs held) made on a copy of
        the filter as it was after the last pose before it, i.e. from the estimate the
        estimator published there, with the same relnav-core code
        (``relnav._relnav.predict_from``, which continues the published bits exactly); no
        estimate (NaN, ``lost``) after a pose whose filter was lost; before the first pose the
        prediction from ``setup``'s ``x0``/``p0`` at ``t0_s`` for ``init="given"``, no
        estimate for ``"first_measurement"``. Bit for bit the in-process track
        (``tests/test_bus_hostile.py``). Inputs: (len(t_s), 3) per grid row, or None (0)."""
        n = len(t_s)
        rows = np.asarray(rows, dtype=np.int64)
        t_s = np.asarray(t_s, dtype=float)
        if rows.shape != (self._n(filter),) or (rows.size and (np.any(np.diff(rows) <= 0) or rows[0] < 0 or rows[-1] >= n)):
            raise ValueError(f"rows must be {self._n(filter)} increasing indices into the grid of {n} rows, got shape {rows.shape}")
        zeros = np.zeros((n, 3))
        f_all = zeros if force_body_n is None else np.asarray(force_body_n, dtype=float)
        tau_all = zeros if torque_body_nm is None else np.asarray(torque_body_nm, dtype=float)
        base = self.as_run_filter(filter).placed(rows, n, t_s)
        states, covs, lost = base.states.copy(), base.covariances.copy(), base.lost.copy()
        inertia = np.asarray(setup.inertia_kg_m2, dtype=float)
        f_psd, tau_psd = psd3("force_psd_n2_s", setup.force_psd_n2_s), psd3("torque_psd_n2m2_s", setup.torque_psd_n2m2_s)
        answered = np.zeros(n, dtype=bool)
        answered[rows[self.tracks[filter].bus_field("seq")]] = True
        # the stretches between poses: (first row, end row, the pose row before, or -1)
        bounds = np.r_[rows, n]
        stretches = [(int(a) + 1, int(b), int(a)) for a, b in zip(bounds[:-1], bounds[1:])]
        if rows.size == 0 or rows[0] > 0:
            stretches.insert(0, (0, int(rows[0]) if rows.size else n, -1))
        for lo, hi, at in stretches:
            if hi <= lo:
                continue
            if at < 0:
                if setup.init != "given":
                    continue  # no filter before its first measurement
                x, p, t0, start = np.asarray(setup.x0, dtype=float), np.asarray(setup.p0, dtype=float), float(setup.t0_s), True
            elif not answered[at]:
                continue  # a pose left unanswered by a fault: nothing to predict from
            elif lost[at]:
                lost[lo:hi] = True  # the filter is lost until the next measurement
                continue
            else:
                x, p, t0, start = states[at], covs[at], float(t_s[at]), False
            out = _wire.predict_from(
                filter, np.ascontiguousarray(x), np.ascontiguousarray(p), t0, np.ascontiguousarray(t_s[lo:hi]),
                float(setup.mass_kg), inertia, f_psd, tau_psd,
                force_body_n=np.ascontiguousarray(f_all[lo:hi]), torque_body_nm=np.ascontiguousarray(tau_all[lo:hi]),
                max_dt_s=float(setup.max_substep_s), mekf_mean_propagation=setup.mekf_mean_propagation, start=start,
            )
            ok = np.asarray(out["ok"], dtype=bool)
            states[lo:hi] = np.where(ok[:, None], out["states"], np.nan)
            covs[lo:hi] = np.where(ok[:, None, None], out["covariances"], np.nan)
            lost[lo:hi] = ~ok
        return dataclasses.replace(base, states=states, covariances=covs, lost=lost)

    def _n(self, filter: str) -> int:
        """Poses in the stream."""
        return self.n_poses if self.n_poses >= 0 else len(self.tracks[filter])

    def latency_s(self, filter: str = "ukf") -> np.ndarray:
        """Publish-to-estimate latency per pose (s) for ``filter`` (the UKF's estimate is
        published after the MEKF's, so its latency covers both)."""
        tr = self.tracks[filter]
        return (tr.bus_field("received_ns") - self.sent_ns[tr.bus_field("seq")]) * 1e-9
