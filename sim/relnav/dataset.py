"""A campaign as a dataset: ``campaign.nc`` (xarray, NetCDF-4 through h5netcdf).

:func:`campaign_dataset` stacks a campaign's trial files into one :class:`xarray.Dataset`,
:func:`write_campaign` writes it atomically, :func:`open_campaign` (``relnav.open_campaign``)
reads it back into memory. Layout (``docs/data-format.md``):

* dimensions ``filter``, ``trial`` (coordinate: the trial's seed), ``time`` (s, every
  ``record_every``-th truth step), ``state`` (the 12 error states ``rx .. wz``, attitude as
  ``δθ`` with ``q_true = q_est ⊗ exp(δθ)``; coordinate ``state_unit``), ``thruster``,
  ``axis`` (x, y, z), ``tilt`` (the two misalignment axes);
* ``error`` (filter, trial, time, state): signed ``truth ⊟ estimate``; ``sigma``: the
  filter's own 1σ; ``nees``, ``nis`` (filter, trial, time); ``gated`` (updates the NIS gate
  refused in the recorded step's window); ``firing`` (trial, time): a thruster was open in
  that window; ``rms_steady``, ``rms_whole`` (filter, trial, state); ``reinit``,
  ``diverged`` (filter, trial); ``valid_images``, ``outliers`` (trial);
* ``dispersion_<section>_<item>``: each trial's ``[dispersion]`` draws (zeros for items that
  are off), units in the variable's attributes;
* attributes: units, ``relnav_version``, ``git_commit``, ``scenario_resolved`` (the
  validated scenario, defaults filled in, as JSON), ``scenario_raw``, ``dispersion``.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import subprocess
from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

from relnav.dispersion import ITEMS, describe
from relnav.metrics import ERROR_NAMES
from relnav.results import json_default, relnav_version
from relnav.scenario import Scenario

if TYPE_CHECKING:
    import xarray as xr

#: the unit of each error state, in ``ERROR_NAMES`` order
ERROR_UNITS = ("m",) * 3 + ("m/s",) * 3 + ("rad",) * 3 + ("rad/s",) * 3
CAMPAIGN_FILE = "campaign.nc"


@functools.lru_cache(maxsize=1)
def git_commit() -> str:
    """The commit of the source tree relnav runs from (``unknown`` outside a git checkout)."""
    here = Path(__file__).resolve().parent
    try:
        p = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.TimeoutExpired):
        return "unknown"
    if p.returncode != 0:
        return "unknown"
    dirty = subprocess.run(["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"],
                           capture_output=True, text=True, timeout=5)
    return p.stdout.strip() + ("-dirty" if dirty.returncode == 0 and dirty.stdout.strip() else "")


def _plain(o: Any) -> Any:
    """A validated scenario section as JSON-able data (dataclasses → dicts, arrays → lists)."""
    if dataclasses.is_dataclass(o) and not isinstance(o, type):
        return {f.name: _plain(getattr(o, f.name)) for f in dataclasses.fields(o) if f.name != "raw"}
    if isinstance(o, dict):
        return {str(k): _plain(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_plain(v) for v in o]
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    return o


def resolved_scenario(scenario: Scenario) -> dict[str, Any]:
    """The scenario as it was validated: every key, defaults filled in, pulses resolved."""
    out: dict[str, Any] = {
        "name": scenario.name, "description": scenario.description, "source": scenario.source,
        "timing": _plain(scenario.timing), "body": _plain(scenario.body), "initial": _plain(scenario.initial),
        "thrusters": _plain(scenario.thrusters), "disturbance": _plain(scenario.disturbance),
        "camera": _plain(scenario.camera), "filter": _plain(scenario.filter),
        "statistics": _plain(scenario.statistics), "dispersion": describe(scenario.dispersion),
    }
    return out


def provenance(scenario: Scenario) -> dict[str, str]:
    """Key-value metadata every relnav data file carries (NetCDF attributes, parquet
    key-value metadata): all strings."""
    return {
        "relnav_version": relnav_version(),
        "git_commit": git_commit(),
        "scenario_name": scenario.name,
        "scenario_resolved": json.dumps(resolved_scenario(scenario), default=json_default),
        "scenario_raw": json.dumps(scenario.raw, default=json_default),
        "conventions": "state [r_m, v_m_s, q (w, x, y, z), omega_b_rad_s]; error truth - estimate with "
                       "q_true = q_est * exp(dtheta) (docs/conventions.md)",
    }


def dispersion_variable(key: str) -> str:
    """The dataset variable of dispersion item ``key`` (``thrusters.force_scale`` →
    ``dispersion_thrusters_force_scale``)."""
    return "dispersion_" + key.replace(".", "_")


def _dispersion_dims(spec_key: str) -> tuple[str, ...]:
    spec = next(s for s in ITEMS if s.key == spec_key)
    if spec.per_thruster:
        return ("trial", "thruster") if spec.width == 1 else ("trial", "thruster", "tilt")
    return ("trial",) if spec.width == 1 else ("trial", "axis")


def campaign_dataset(scenario: Scenario, z: dict[str, np.ndarray], seeds: Sequence[int], record_every: int) -> "xr.Dataset":
    """The dataset of the stacked trial arrays ``z`` (:func:`relnav.montecarlo.load_trials`)."""
    import xarray as xr

    kinds = [k for k in ("mekf", "ukf", "rmekf") if f"{k}_err12" in z]
    t = z["t_s"][0]
    n_thr = scenario.thrusters.geometry.count

    def per_filter(suffix: str) -> np.ndarray:
        return np.stack([z[f"{k}_{suffix}"] for k in kinds])

    data: dict[str, Any] = {
        "error": (("filter", "trial", "time", "state"), per_filter("err12"),
                  {"long_name": "signed error truth - estimate (attitude as dtheta)", "units": "see state_unit"}),
        "sigma": (("filter", "trial", "time", "state"), per_filter("sig12"),
                  {"long_name": "the filter's own 1-sigma (sqrt of the covariance diagonal)", "units": "see state_unit"}),
        "nees": (("filter", "trial", "time"), per_filter("nees"), {"long_name": "NEES (12 dof when consistent)", "units": "1"}),
        "nis": (("filter", "trial", "time"), per_filter("nis"), {"long_name": "NIS (6 dof when consistent)", "units": "1"}),
        "gated": (("filter", "trial", "time"), per_filter("gated"),
                  {"long_name": "updates refused by the NIS gate in the recorded step's window", "units": "1"}),
        "firing": (("trial", "time"), z["firing"], {"long_name": "a thruster was open in the recorded step's window",
                                                    "units": "1"}),
        "rms_steady": (("filter", "trial", "state"), per_filter("rms12"),
                       {"long_name": f"RMS error over t >= {scenario.statistics.from_s:g} s", "units": "see state_unit"}),
        "rms_whole": (("filter", "trial", "state"), per_filter("rms12_all"),
                      {"long_name": "RMS error over the whole run", "units": "see state_unit"}),
        "reinit": (("filter", "trial"), per_filter("reinit"), {"long_name": "re-initialisations", "units": "1"}),
        "diverged": (("filter", "trial"), per_filter("diverged").astype(np.int8),
                     {"long_name": "flagged diverged by the windowed NIS test (1) or not (0)", "units": "1"}),
        "valid_images": (("trial",), z["valid_images"], {"long_name": "valid camera images", "units": "1"}),
        "outliers": (("trial",), z["outliers"], {"long_name": "Type I outliers injected", "units": "1"}),
    }
    for spec in ITEMS:
        name = dispersion_variable(spec.key)
        values = z.get(name)
        if values is None:
            continue
        dims = _dispersion_dims(spec.key)
        data[name] = (dims, values[..., 0] if spec.width == 1 else values,
                      {"units": spec.unit or "1", "long_name": f"[dispersion] {spec.key}: the trial's draw (0: off)",
                       "dispersed": int(spec.key in scenario.dispersion.spreads)})
    coords = {
        "filter": kinds,
        "trial": np.asarray(seeds, dtype=np.int64),
        "time": ("time", t, {"units": "s"}),
        "state": list(ERROR_NAMES),
        "state_unit": ("state", list(ERROR_UNITS)),
        "thruster": np.arange(n_thr),
        "axis": ["x", "y", "z"],
        "tilt": ["a", "b"],
    }
    attrs: dict[str, Any] = {
        "title": f"Monte Carlo campaign of {scenario.name}: {len(seeds)} trials",
        **provenance(scenario),
        "dispersion": json.dumps(describe(scenario.dispersion), default=json_default),
        "statistics_from_s": float(scenario.statistics.from_s),
        "record_every": int(record_every),
        "truth_dt_s": float(scenario.timing.dt_s),
        "nees_dof": 12,
        "nis_dof": 6,
    }
    return xr.Dataset(data, coords=coords, attrs=attrs)


def write_campaign(ds: "xr.Dataset", out: Path) -> Path:
    """Write ``ds`` to ``out/campaign.nc`` atomically (a temporary file, then renamed)."""
    path = Path(out) / CAMPAIGN_FILE
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        ds.to_netcdf(tmp, engine="h5netcdf")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def open_campaign(directory: str | Path) -> "xr.Dataset":
    """The dataset of the campaign in ``directory`` (its ``campaign.nc``), in memory: the
    file is closed when this returns."""
    import xarray as xr

    path = Path(directory) / CAMPAIGN_FILE
    if not path.exists():
        raise FileNotFoundError(f"{path}: no campaign dataset (run relnav montecarlo with --out {directory})")
    return xr.load_dataset(path, engine="h5netcdf")
