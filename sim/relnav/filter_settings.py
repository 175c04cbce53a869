"""The keyword arguments ``relnav.run_filter`` takes from a scenario, defined once.

In-process runs (``relnav.runs``), the streamed replay (``relnav.replay_run``) and the
benchmarks build their filters from these, so a ``[filter]`` or ``[camera]`` setting cannot
reach one path and not another. This module imports neither MuJoCo nor OpenCV (a replay
loads neither).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from relnav.scenario import Scenario


def cov_frame(scenario: "Scenario") -> str:
    """``run_filter``'s ``attitude_cov_frame`` for this camera (``Measurements.cov_frame``)."""
    return "observer" if scenario.camera.covariance_frame == "observer" else "body"


def filter_kwargs(scenario: "Scenario") -> dict[str, Any]:
    """Every ``relnav.run_filter`` setting that comes from the scenario."""
    fs = scenario.filter
    f_psd, tau_psd = fs.psds(scenario.disturbance)
    mass, inertia = scenario.filter_body()  # [filter] mass_kg / inertia_kg_m2, else the nominal [body]
    return dict(
        mass_kg=mass,
        inertia_kg_m2=inertia,
        force_psd_n2_s=f_psd,
        torque_psd_n2m2_s=tau_psd,
        P0=fs.p0(),
        gate_probability=fs.gate_probability,
        max_dt_s=fs.max_dt_s,
        attitude_cov_frame=cov_frame(scenario),
        mekf_mean_propagation=fs.mekf_mean_propagation,
        rmekf_dof=fs.rmekf_dof,
        rmekf_r_is_covariance=fs.rmekf_r_is_covariance,
        rmekf_max_iterations=fs.rmekf_max_iterations,
        rmekf_tolerance=fs.rmekf_tolerance,
        rmekf_noise=fs.rmekf_noise,
        rmekf_outlier_rate=fs.rmekf_outlier_rate,
        rmekf_outlier_factor=fs.rmekf_outlier_factor,
    )
