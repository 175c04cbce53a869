"""Type stubs of the native module ``relnav._relnav`` (the pyo3 bindings in ``rust/relnav-py``).

Checked against the built module by ``.venv/bin/python -m mypy.stubtest relnav._relnav``
(names, parameters, defaults, positional-only markers, classes): ``tests/test_stubs.py``.
``help(relnav.<name>)`` shows each binding's own docstring (arguments with units and
shapes, returns, raises).

One coercion rule for array arguments (``npt.ArrayLike`` here): each is taken as
``numpy.asarray(a, dtype=numpy.float64)`` takes it (``dtype=bool`` for masks such as
``valid``): lists, tuples, ints, float32 and non-contiguous arrays are accepted, as numpy
functions accept them. Its shape is then checked: a wrong shape is a ``ValueError`` naming
the argument and the shape wanted; something numpy cannot make float64 of is a
``TypeError``. Noise intensities (PSDs) are a number, a (3,) diagonal or a (3, 3) matrix.
An output that would not fit in the memory available is a ``MemoryError``, raised before
anything is allocated.
"""

from typing import Any, Self, final, type_check_only

import numpy as np
import numpy.typing as npt

__all__ = [
    "__version__",
    "propagate",
    "pcrb_information",
    "WIRE_VERSION",
    "WIRE_REASONS",
    "wire_encode_camera_pose",
    "wire_encode_camera_poses",
    "wire_encode_configure",
    "wire_encode_end_of_run",
    "wire_encode_estimate",
    "wire_decode",
    "wire_peek",
    "wire_decode_estimates",
    "wire_message_len",
    "wire_field_offsets",
    "Mekf",
    "Ukf",
    "Rmekf",
    "run_filter",
    "run_filter_late",
    "predict_from",
    "nees",
    "chi2_quantile",
    "init_from_measurement",
    "interval_inputs",
]

__version__: str

def propagate(
    x0: npt.ArrayLike,
    dt_s: float,
    steps: int,
    mass_kg: float,
    inertia_kg_m2: npt.ArrayLike,
    force_body_n: npt.ArrayLike | None = None,
    torque_body_nm: npt.ArrayLike | None = None,
    force_obs_n: npt.ArrayLike | None = None,
    torque_obs_nm: npt.ArrayLike | None = None,
) -> npt.NDArray[np.float64]:
    """RK4-propagate ``x0`` over ``steps`` steps; returns a ``(steps + 1, 13)`` array.
    ``MemoryError`` (before allocating) if the trajectory would not fit in memory."""

# --- bus messages (relnav-wire; layout in docs/wire.md) ---------------------------------

WIRE_VERSION: int
WIRE_REASONS: list[str]

def wire_encode_camera_pose(
    target: str,
    seq: int,
    t_s: float,
    r_m: npt.ArrayLike,
    q_obs_from_body: npt.ArrayLike,
    cov_6x6: npt.ArrayLike,
    force_body_n: npt.ArrayLike | None = None,
    torque_body_nm: npt.ArrayLike | None = None,
    validate: bool = True,
    attitude_cov_frame: str = "body",
) -> bytes:
    """Encode one camera pose (456 bytes); ``validate`` decodes it back and raises ``ValueError``;
    ``attitude_cov_frame`` (``"body"`` or ``"observer"``) names the axes of ``cov_6x6``'s attitude block."""

def wire_encode_camera_poses(
    target: str,
    t_s: npt.ArrayLike,
    r_m: npt.ArrayLike,
    q_obs_from_body: npt.ArrayLike,
    cov_6x6: npt.ArrayLike,
    force_body_n: npt.ArrayLike | None = None,
    torque_body_nm: npt.ArrayLike | None = None,
    seq0: int = 0,
    attitude_cov_frame: str = "body",
) -> list[bytes]:
    """Encode (and validate) a whole run of poses, sequence numbers ``seq0, seq0 + 1, ...``."""

def wire_encode_configure(
    target: str,
    run_id: int,
    mass_kg: float,
    inertia_kg_m2: npt.ArrayLike,
    force_psd_n2_s: npt.ArrayLike,
    torque_psd_n2m2_s: npt.ArrayLike,
    x0: npt.ArrayLike,
    p0: npt.ArrayLike,
    t0_s: float = 0.0,
    init: str = "given",
    filters: list[str] = ...,
    gate_probability: float | None = None,
    max_substep_s: float = 0.01,
    validate: bool = True,
    mekf_mean_propagation: str = "rk4",
    rmekf_dof: float = 20.0,
    rmekf_r_is_covariance: bool = False,
    rmekf_max_iterations: int = 10,
    rmekf_tolerance: float = 0.001,
    rmekf_noise: str = "student_t",
    rmekf_outlier_rate: float = 0.05,
    rmekf_outlier_factor: float = 5.0,
    history_len: int = 0,
) -> bytes:
    """Encode a target's filter configuration (starts its run); ``filters`` (a subset of
    ``["mekf", "ukf", "rmekf"]``) defaults to ``["mekf", "ukf"]``."""

def wire_encode_end_of_run(target: str, run_id: int, sent: int, shutdown: bool = False) -> bytes:
    """Encode an end-of-run (``sent`` payloads were put on the pose key)."""

def wire_encode_estimate(
    target: str,
    filter: str,
    seq: int,
    t_s: float,
    state: npt.ArrayLike,
    covariance: npt.ArrayLike,
    nis: float = 0.0,
    accepted: bool = True,
    validate: bool = True,
) -> bytes:
    """Encode an estimate (the estimator's output; for tests and benchmarks)."""

def wire_decode(data: bytes) -> dict[str, Any]:
    """Decode and validate one message into a dict (``"kind"`` names it); ``ValueError`` if malformed."""

def wire_decode_estimates(payloads: list[bytes]) -> dict[str, Any]:
    """Decode and validate many estimates at once into arrays (``seq``, ``t_s``, ``state`` (n, 13), ``covariance`` (n, 12, 12), ...)."""

def wire_peek(data: bytes) -> tuple[str, str | None, int | None]:
    """Header-checked ``(kind, filter, seq)`` of a message without validating its body (filter and seq for estimates only)."""

def wire_message_len(kind: str) -> int:
    """Bytes in a message of ``kind`` (``"camera_pose"``, ``"estimate"``, ...)."""

def wire_field_offsets(kind: str) -> list[tuple[str, int, int]]:
    """``(field, offset, length)`` of each field of ``kind``, offsets from the message start (header is bytes 0..8)."""

# --- filters (relnav-core filter/mekf/ukf/rmekf; docs/filters.md) -----------------------------

# At run time the three filters are separate pyo3 classes with the same methods (one Rust
# macro, `filter_class!`); this stub-only base writes them once. stubtest checks every
# method of the run-time classes against it; that the base names no method a class lacks is
# tests/test_stubs.py's `test_the_stub_only_filter_base_names_only_real_methods`.
@type_check_only
class _Filter:
    def __new__(
        cls,
        x0: npt.ArrayLike,
        P0: npt.ArrayLike,
        mass_kg: float,
        inertia_kg_m2: npt.ArrayLike,
        force_psd_n2_s: npt.ArrayLike,
        torque_psd_n2m2_s: npt.ArrayLike,
        gate_probability: float | None = None,
        max_dt_s: float = 0.01,
        t0_s: float = 0.0,
        mekf_mean_propagation: str = "rk4",
        rmekf_dof: float = 20.0,
        rmekf_r_is_covariance: bool = False,
        rmekf_max_iterations: int = 10,
        rmekf_tolerance: float = 0.001,
        rmekf_noise: str = "student_t",
        rmekf_outlier_rate: float = 0.05,
        rmekf_outlier_factor: float = 5.0,
    ) -> Self:
        """``x0`` (13,), ``P0`` (12, 12) on ``[dr, dv, dtheta, domega]``; PSDs (the paper's
        Wc1 in N^2 s, observer axes; Wc2 in N^2 m^2 s, body axes) a number, (3,) or (3, 3)
        (``relnav.psd``); ``max_dt_s`` (the longest prediction substep) defaults to 0.01 s."""
    def predict(
        self,
        dt_s: float,
        force_body_n: npt.ArrayLike | None = None,
        torque_body_nm: npt.ArrayLike | None = None,
    ) -> int:
        """Predict by ``dt_s`` in substeps of at most ``max_dt_s``; returns the substep count."""
    def predict_to(
        self,
        t_s: float,
        force_body_n: npt.ArrayLike | None = None,
        torque_body_nm: npt.ArrayLike | None = None,
    ) -> int:
        """Predict to the absolute time ``t_s``; returns the substep count."""
    def update(
        self,
        r_m: npt.ArrayLike,
        q: npt.ArrayLike,
        R: npt.ArrayLike,
        attitude_cov_frame: str = "body",
    ) -> tuple[float, bool]:
        """Update at the current time with ``r_m`` (3,), ``q`` (4,) [w,x,y,z], ``R`` (6, 6) on
        ``[r (m), dtheta (rad)]``, its attitude block in ``attitude_cov_frame`` axes
        (``"body"``: ``q_true = q_meas ⊗ exp(dθ)``; ``"observer"``: ``q_true = exp(dθ) ⊗ q_meas``,
        rotated by the filter with its predicted attitude); returns ``(nis, accepted)``."""
    def process(
        self,
        t_s: float,
        r_m: npt.ArrayLike,
        q: npt.ArrayLike,
        R: npt.ArrayLike,
        force_body_n: npt.ArrayLike | None = None,
        torque_body_nm: npt.ArrayLike | None = None,
        attitude_cov_frame: str = "body",
    ) -> tuple[float, bool]:
        """Predict to ``t_s`` with the inputs held, then update (``attitude_cov_frame`` as in
        ``update``); returns ``(nis, accepted)``."""
    def nees(self, x_true: npt.ArrayLike) -> float:
        """NEES of the current estimate against ``x_true`` (13,)."""
    @property
    def state(self) -> npt.NDArray[np.float64]:
        """The estimate (13,)."""
    @property
    def covariance(self) -> npt.NDArray[np.float64]:
        """The error covariance (12, 12) on ``[dr, dv, dtheta, domega]``."""
    @property
    def time_s(self) -> float:
        """Time of the estimate (s)."""
    @property
    def kind(self) -> str:
        """``"mekf"``, ``"ukf"`` or ``"rmekf"``."""

@final
class Mekf(_Filter):
    """The multiplicative EKF of relnav-core (docs/filters.md)."""

@final
class Ukf(_Filter):
    """The multiplicative UKF (USQUE) of relnav-core (docs/filters.md)."""

@final
class Rmekf(_Filter):
    """The robust MEKF of relnav-core (docs/filters.md): the MEKF's prediction and a
    variational-Bayes update for heavy-tailed noise, one noise scale per image:
    ``rmekf_noise = "student_t"`` (``rmekf_dof`` > 0, > 2 with ``rmekf_r_is_covariance``) or
    ``"mixture"`` (an outlier of ``rmekf_outlier_factor`` > 1 times the variance with prior
    probability ``rmekf_outlier_rate`` in [0, 1)); ``rmekf_max_iterations`` 1..100,
    ``rmekf_tolerance`` in (0, 1)."""

def run_filter(
    kind: str,
    t_s: npt.ArrayLike,
    r_m: npt.ArrayLike,
    q: npt.ArrayLike,
    R: npt.ArrayLike,
    mass_kg: float,
    inertia_kg_m2: npt.ArrayLike,
    force_psd_n2_s: npt.ArrayLike,
    torque_psd_n2m2_s: npt.ArrayLike,
    P0: npt.ArrayLike,
    x0: npt.ArrayLike | None = None,
    t0_s: float | None = None,
    omega0_b_rad_s: npt.ArrayLike | None = None,
    force_body_n: npt.ArrayLike | None = None,
    torque_body_nm: npt.ArrayLike | None = None,
    valid: npt.ArrayLike | None = None,
    gate_probability: float | None = None,
    max_dt_s: float = 0.01,
    attitude_cov_frame: str = "body",
    mekf_mean_propagation: str = "rk4",
    rmekf_dof: float = 20.0,
    rmekf_r_is_covariance: bool = False,
    rmekf_max_iterations: int = 10,
    rmekf_tolerance: float = 0.001,
    rmekf_noise: str = "student_t",
    rmekf_outlier_rate: float = 0.05,
    rmekf_outlier_factor: float = 5.0,
) -> dict[str, Any]:
    """Run ``kind`` ("mekf" | "ukf" | "rmekf") over N measurements (GIL released).

    ``t_s`` (N,), ``r_m`` (N, 3), ``q`` (N, 4), ``R`` (6, 6) or (N, 6, 6), its attitude block
    in ``attitude_cov_frame`` axes (``"body"`` or ``"observer"``); inputs (N, 3), row k held
    over the interval ending at ``t_s[k]``; ``valid`` (N,) False = missed frame. Without
    ``x0`` the filter starts from row 0's measurement. A step that fails the covariance
    health check does not raise: the filter is lost (rows NaN) until the next valid row,
    where it restarts from that measurement with ``P0`` (v = 0, rate ``omega0_b_rad_s``, else
    ``x0``'s, else 0). Returns ``states`` (N, 13), ``covariances`` (N, 12, 12), ``nis`` (N,)
    (NaN where no update ran), ``accepted`` (N,), ``updated`` (N,), ``reinit`` (N,) bool
    (restarted at that row), ``lost`` (N,) bool (no valid estimate at that row), ``r_scale``
    (N,) (the factor the update multiplied R by: 1 for the MEKF and UKF, the robust MEKF's
    ``1/E[lambda]``, times ``(nu - 2)/nu`` when R is the covariance; NaN where no update ran) and ``reinit_count`` (int). ``max_dt_s`` (the longest prediction substep) defaults to 0.01 s.
    ``mekf_mean_propagation``: ``"rk4"`` or ``"first_order"`` (one Euler step of the full
    model per substep, the paper's eq. 30); the UKF ignores it (docs/filters.md).
    ``rmekf_dof`` (> 0; > 2 with ``rmekf_r_is_covariance``: R is the Student-t noise's
    covariance, not its scale), ``rmekf_max_iterations`` (1..100), ``rmekf_tolerance`` (in
    (0, 1)): the robust MEKF's Student-t settings; the other filters ignore them."""

def predict_from(
    kind: str,
    x: npt.ArrayLike,
    P: npt.ArrayLike,
    t_s: float,
    t_out: npt.ArrayLike,
    mass_kg: float,
    inertia_kg_m2: npt.ArrayLike,
    force_psd_n2_s: npt.ArrayLike,
    torque_psd_n2m2_s: npt.ArrayLike,
    force_body_n: npt.ArrayLike | None = None,
    torque_body_nm: npt.ArrayLike | None = None,
    max_dt_s: float = 0.01,
    mekf_mean_propagation: str = "rk4",
    start: bool = False,
) -> dict[str, Any]:
    """Predictions of ``kind`` from one estimate ``(x (13,), P (12, 12), t_s)`` to each of
    ``t_out`` (M,), row k's inputs (M, 3) held, each on a copy (GIL released): what
    ``run_filter`` reports on rows without a measurement. ``start=False``: an estimate the
    filter made (taken bit for bit, relnav-core ``AnyFilter::resume``); ``start=True``: a
    run's initial state (built as ``run_filter(x0=...)`` starts). Returns ``states`` (M, 13),
    ``covariances`` (M, 12, 12) and ``ok`` (M,) bool (False: the prediction failed its
    health check, NaN)."""

def run_filter_late(
    kind: str,
    t_s: npt.ArrayLike,
    r_m: npt.ArrayLike,
    q: npt.ArrayLike,
    R: npt.ArrayLike,
    mass_kg: float,
    inertia_kg_m2: npt.ArrayLike,
    force_psd_n2_s: npt.ArrayLike,
    torque_psd_n2m2_s: npt.ArrayLike,
    P0: npt.ArrayLike,
    arrival: npt.ArrayLike,
    history_len: int,
    omega0_b_rad_s: npt.ArrayLike | None = None,
    force_body_n: npt.ArrayLike | None = None,
    torque_body_nm: npt.ArrayLike | None = None,
    gate_probability: float | None = None,
    max_dt_s: float = 0.01,
    attitude_cov_frame: str = "body",
    mekf_mean_propagation: str = "rk4",
    rmekf_dof: float = 20.0,
    rmekf_r_is_covariance: bool = False,
    rmekf_max_iterations: int = 10,
    rmekf_tolerance: float = 0.001,
    rmekf_noise: str = "student_t",
    rmekf_outlier_rate: float = 0.05,
    rmekf_outlier_factor: float = 5.0,
) -> dict[str, Any]:
    """Run ``kind`` over N measurements (rows in image-time order) that arrive in the order
    ``arrival`` (a permutation of 0..N), GIL released: a late row is inserted at its image
    time and the rows after it are filtered again, within ``history_len`` rows; an older one
    is refused. Returns per row the final estimate at its image time (``states``,
    ``covariances``, ``nis``, ``accepted``, ``updated``, ``refused``), per arrival the
    published estimate at the newest image time (``current_t_s``, ``current_states``) and
    ``refiltered``, and ``refusals`` [(row, reason)]."""

def nees(
    states: npt.ArrayLike, covariances: npt.ArrayLike, truth: npt.ArrayLike
) -> npt.NDArray[np.float64]:
    """NEES per row: ``states`` (N, 13), ``covariances`` (N, 12, 12), ``truth`` (N, 13)."""

def chi2_quantile(p: float, dof: float) -> float:
    """Chi-square inverse CDF (the filters' gate: ``chi2_quantile(p, 6)``)."""

def init_from_measurement(
    r_m: npt.ArrayLike, q: npt.ArrayLike, omega_b_rad_s: npt.ArrayLike | None = None
) -> npt.NDArray[np.float64]:
    """The filters' initial state from a measured pose: ``[r, 0, q, omega or 0]`` (13,)."""

def interval_inputs(
    t_steps: npt.ArrayLike,
    u_steps: npt.ArrayLike,
    t_images: npt.ArrayLike,
    valid: npt.ArrayLike | None = None,
) -> npt.NDArray[np.float64]:
    """Per-image inputs (M, 3) for ``run_filter`` and the bus: ``u_steps`` (N-1, 3) is held over
    ``[t_steps[k], t_steps[k+1])``; each image gets the mean over the interval since the
    previous valid image (impulse-preserving, so missed frames keep every pulse)."""

def pcrb_information(
    x_true: npt.ArrayLike,
    dt_s: float,
    mass_kg: float,
    inertia_kg_m2: npt.ArrayLike,
    force_psd_n2_s: npt.ArrayLike,
    torque_psd_n2m2_s: npt.ArrayLike,
    p0: npt.ArrayLike,
    meas_cov: npt.ArrayLike,
    meas_valid: npt.ArrayLike,
    start: int = 0,
    force_body_n: npt.ArrayLike | None = None,
    torque_body_nm: npt.ArrayLike | None = None,
    attitude_cov_frame: str = "body",
) -> npt.NDArray[np.float64]:
    """PCRB information ``J_k`` (N, 12, 12) along one truth trajectory ``x_true`` (N, 13)
    (covariance form, ``relnav_core::pcrb``); rows before ``start`` are zero. The noise
    intensities (a number, (3,) or (3, 3), as ``psd3``) are the TRUE ones; ``meas_cov`` (N, 6, 6) is used where ``meas_valid``,
    its attitude block in ``attitude_cov_frame`` axes (``"observer"``: rotated into body axes
    with the TRUE attitude of each step)."""
