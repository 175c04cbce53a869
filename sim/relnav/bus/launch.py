"""A bus with an estimator ready on it (:func:`estimator_bus`): found at given endpoints,
or started here on loopback (behind a TLS router with access control if ``secure``)."""

from __future__ import annotations

import contextlib
import os
from pathlib import Path
from typing import Iterator, Sequence

from relnav.bus.client import Bus
from relnav.bus.common import PREFIX, BusError
from relnav.bus.process import EstimatorProcess, free_endpoint, tcp_endpoint
from relnav.bus.session import Router


@contextlib.contextmanager
def estimator_bus(
    connect: Sequence[str] = (),
    *,
    mode: str = "peer",
    binary: str | os.PathLike[str] | None = None,
    log_path: str | os.PathLike[str] | None = None,
    timeout_s: float = 20.0,
    prefix: str = PREFIX,
    config_file: str | os.PathLike[str] | None = None,
    secure: str | os.PathLike[str] | None = None,
    secure_transport: str | None = None,
    on_estimator_loss: str = "fail",
    recovery_timeout_s: float = 30.0,
    estimator_args: Sequence[str] = (),
) -> Iterator[Bus]:
    """A bus with an estimator ready on it: with ``connect`` endpoints, find the estimator
    there (directly or through a router); without, start one on a free loopback port and
    stop it (by pid) on the way out, whatever happens.

    ``secure``: a lab directory (``python -m relnav.security lab DIR``): the bus connects
    as the ``camera`` identity over mutual TLS; without ``connect``, a TLS router with the
    access-control policy is started on loopback (in this process) and the estimator
    connects to it as ``estimator``; ``secure_transport``: ``"quic"`` or ``"tls"`` for that
    loopback router (default ``security.DEFAULT_TRANSPORT``). ``config_file``: a Zenoh config for the bus's session.
    ``on_estimator_loss="restart"`` restarts the estimator this started (see :class:`Bus`)."""
    import tempfile

    est = None
    router = None
    tmp = None
    restart = None
    try:
        if secure:
            from relnav import security

            tmp = tempfile.TemporaryDirectory(prefix="relnav-bus-")
            cfg_dir = Path(tmp.name)

            try:
                lab = security.Lab.load(secure)
                lab.credential(security.CAMERA)
                if not connect:
                    lab.credential(security.ESTIMATOR)
                    lab.credential(security.ROUTER)
            except (OSError, KeyError, ValueError) as e:
                raise BusError(f"secure lab {secure}: {str(e).strip(chr(34))}") from None
            if connect:
                if mode != "client":
                    raise BusError("a secure bus connects to a router: use mode='client'")
                config_file = security.write_config(cfg_dir / "camera.json5", security.client_config(lab, security.CAMERA, list(connect)))
            else:
                ep = free_endpoint(secure_transport or security.DEFAULT_TRANSPORT)
                rcfg = security.write_config(cfg_dir / "router.json5", security.router_config(lab, [ep], prefix=prefix))
                ecfg = security.write_config(cfg_dir / "estimator.json5", security.client_config(lab, security.ESTIMATOR, [ep]))
                config_file = security.write_config(cfg_dir / "camera.json5", security.client_config(lab, security.CAMERA, [ep]))
                router = Router([ep], config_file=str(rcfg)).open()
                est = EstimatorProcess(
                    mode="client", binary=binary, log_path=log_path, prefix=prefix,
                    extra_args=["--zenoh-config", str(ecfg), *estimator_args],
                ).start()
                connect, mode = [], "client"
        elif not connect:
            ep = tcp_endpoint("127.0.0.1")
            est = EstimatorProcess(listen=[ep], binary=binary, log_path=log_path, prefix=prefix, extra_args=estimator_args).start()
            connect, mode = [ep], "peer"
        if on_estimator_loss == "restart":
            if est is None:
                raise BusError("on_estimator_loss='restart' needs an estimator started here (no connect endpoints)")
            restart = est.restart
        with Bus(connect=connect, mode=mode, prefix=prefix, config_file=config_file,
                 on_estimator_loss=on_estimator_loss, recovery_timeout_s=recovery_timeout_s, restart=restart) as b:
            if est is not None and not est.alive():
                raise BusError(f"the estimator exited at start (code {est.proc.returncode if est.proc else None}); {est.log_text()[-500:]}")
            b.wait_for_estimator(timeout_s=timeout_s)
            yield b
    finally:
        if est is not None:
            est.stop()
        if router is not None:
            router.close()
        if tmp is not None:
            tmp.cleanup()
