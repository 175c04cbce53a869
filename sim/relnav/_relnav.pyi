"""Type stubs of the native module ``relnav._relnav`` (checked by tests/test_stubs.py)."""

from typing import Any

import numpy as np
import numpy.typing as npt

__version__: str

def propagate(
    x0: npt.NDArray[np.float64],
    dt_s: float,
    steps: int,
    mass_kg: float,
    inertia_kg_m2: npt.NDArray[np.float64],
    force_body_n: npt.NDArray[np.float64] | None = None,
    torque_body_nm: npt.NDArray[np.float64] | None = None,
    force_obs_n: npt.NDArray[np.float64] | None = None,
    torque_obs_nm: npt.NDArray[np.float64] | None = None,
) -> npt.NDArray[np.float64]:
    """RK4-propagate ``x0`` over ``steps`` steps; returns a ``(steps + 1, 13)`` array."""

# --- bus messages (relnav-wire; layout in docs/wire.md) ---------------------------------

WIRE_VERSION: int
WIRE_REASONS: list[str]

def wire_encode_camera_pose(
    target: str,
    seq: int,
    t_s: float,
    r_m: npt.NDArray[np.float64],
    q_obs_from_body: npt.NDArray[np.float64],
    cov_6x6: npt.NDArray[np.float64],
    force_body_n: npt.NDArray[np.float64] | None = None,
    torque_body_nm: npt.NDArray[np.float64] | None = None,
    validate: bool = True,
) -> bytes:
    """Encode one camera pose (448 bytes); ``validate`` decodes it back and raises ``ValueError``."""

def wire_encode_camera_poses(
    target: str,
    t_s: npt.NDArray[np.float64],
    r_m: npt.NDArray[np.float64],
    q_obs_from_body: npt.NDArray[np.float64],
    cov_6x6: npt.NDArray[np.float64],
    force_body_n: npt.NDArray[np.float64] | None = None,
    torque_body_nm: npt.NDArray[np.float64] | None = None,
    seq0: int = 0,
) -> list[bytes]:
    """Encode (and validate) a whole run of poses, sequence numbers ``seq0, seq0 + 1, ...``."""

def wire_encode_configure(
    target: str,
    run_id: int,
    mass_kg: float,
    inertia_kg_m2: npt.NDArray[np.float64],
    force_psd_n2_s: npt.NDArray[np.float64],
    torque_psd_n2m2_s: npt.NDArray[np.float64],
    x0: npt.NDArray[np.float64],
    p0: npt.NDArray[np.float64],
    t0_s: float = 0.0,
    init: str = "given",
    filters: list[str] = ["mekf", "ukf"],
    gate_probability: float | None = None,
    max_substep_s: float = 0.01,
    validate: bool = True,
) -> bytes:
    """Encode a target's filter configuration (starts its run)."""

def wire_encode_end_of_run(target: str, run_id: int, sent: int, shutdown: bool = False) -> bytes:
    """Encode an end-of-run (``sent`` payloads were put on the pose key)."""

def wire_encode_estimate(
    target: str,
    filter: str,
    seq: int,
    t_s: float,
    state: npt.NDArray[np.float64],
    covariance: npt.NDArray[np.float64],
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
