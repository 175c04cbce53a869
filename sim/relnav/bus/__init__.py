"""The Zenoh bus between the simulator and the ``relnav-estimator`` process.

The simulator publishes camera poses on ``<prefix>/<target>/camera/pose``; the estimator
(a separate Rust process, possibly on another host) runs the MEKF and the UKF of
``relnav-core`` and publishes ``<prefix>/<target>/estimate/{mekf,ukf,status}``. Every
payload is encoded and decoded by the one implementation in ``relnav-wire`` (through
``relnav._relnav.wire_*``); the byte layout is in ``docs/wire.md``.

A run of one target goes:

1. the estimator is ready: its liveliness token ``<prefix>/estimator/<id>`` is visible and
   our pose and control publishers are matched by its subscribers (a put before that is
   lost);
2. ``Configure`` (the filter configuration, a fresh run id) on ``<prefix>/<target>/control``,
   repeated until the estimator's ``configured`` status for that run id arrives;
3. the poses, sequence numbers 0, 1, 2, ... either flow-controlled (at most ``window``
   poses without both estimates back: as fast as the estimator keeps up, and nothing can be
   dropped) or paced in simulated real time;
4. ``EndOfRun`` saying how many payloads went out on the pose key; the estimator answers
   with the final ``finished`` status once it has received all of them (counters: received,
   rejected per reason, lost from sequence gaps, missing, gated, filter errors).

In code (what ``relnav run --bus`` needs)::

    with bus.estimator_bus() as b:            # starts relnav-estimator on loopback (or connect=[...])
        run = b.run("target0", bus.PoseStream.from_measurements(meas, force, torque), setup)
    mekf = run.as_run_filter("mekf")          # a relnav.track.FilterTrack, one row per pose

The package, one concern per module (each imports only those above it):

* :mod:`~relnav.bus.common`: :class:`BusError`, the key prefix, the filter names;
* :mod:`~relnav.bus.process`: :class:`EstimatorProcess` starts and stops the binary (by pid,
  always, also when a test fails); free loopback endpoints;
* :mod:`~relnav.bus.session`: the Zenoh configuration; :class:`Router`, a session in router
  mode, the hub of a distributed run (``docs/distributed.md``);
* :mod:`~relnav.bus.data`: :class:`FilterSetup`, :class:`PoseStream`, :class:`BusRun`;
* :mod:`~relnav.bus.collector`: files the estimates as they arrive;
* :mod:`~relnav.bus.client`: :class:`Bus`, the run itself and its fault handling;
* :mod:`~relnav.bus.launch`: :func:`estimator_bus`;
* :mod:`~relnav.bus.runfile`: ``bus.npz``, what a shell replay's estimator sent back;
* :mod:`~relnav.bus.cli`: ``python -m relnav.bus router|replay`` runs either from a shell.
  It is a leaf: the package does not import it (only ``python -m relnav.bus`` does), so
  its replay may use :mod:`relnav.runs`, which imports this package.
"""

from relnav.bus.client import LOSS_POLICIES, Bus, sleep_until
from relnav.bus.common import FILTERS, PREFIX, BusError
from relnav.bus.data import BusRun, FilterSetup, PoseStream
from relnav.bus.launch import estimator_bus
from relnav.bus.process import (
    ESTIMATOR_ENV,
    EstimatorProcess,
    find_estimator,
    free_endpoint,
    free_tcp_port,
    free_udp_port,
    repo_root,
    tcp_endpoint,
)
from relnav.bus.runfile import load_run_file
from relnav.bus.session import RECONNECT, Router, zenoh_config
from relnav.track import FilterTrack

__all__ = [
    "BusError",
    "PREFIX",
    "FILTERS",
    "ESTIMATOR_ENV",
    "EstimatorProcess",
    "find_estimator",
    "repo_root",
    "free_tcp_port",
    "free_udp_port",
    "free_endpoint",
    "tcp_endpoint",
    "RECONNECT",
    "zenoh_config",
    "Router",
    "FilterSetup",
    "PoseStream",
    "FilterTrack",
    "BusRun",
    "LOSS_POLICIES",
    "Bus",
    "sleep_until",
    "estimator_bus",
    "load_run_file",
]
