"""Secure distributed runs: a certificate authority, per-process certificates, and the Zenoh
configurations (mutual TLS on every link, an access-control policy on the router).

The model (``docs/security.md``):

- one CA per lab; every process gets a certificate signed by it whose **common name is its
  identity**: ``router``, ``camera`` (the simulator, which puts camera poses and reads the
  estimates), ``estimator``; anything else is a stranger to the policy;
- every link is ``tls/``: the router listens with mutual TLS (``enable_mtls``), so a process
  without a certificate from the lab's CA cannot even open a session; clients check the
  router's certificate against the CA and its address against the certificate's SAN;
- the router applies the access-control list (Zenoh filters messages per directly
  connected node, identified by its certificate's common name, so the policy belongs on the
  router): only ``camera`` may put ``<prefix>/*/camera/pose`` and ``<prefix>/*/control`` and
  only ``estimator`` receives them; only ``estimator`` may put ``<prefix>/*/estimate/**``
  and only ``camera`` (and any extra ``readers``) receives them; the estimator's liveliness
  tokens ``<prefix>/estimator/**`` go from the estimator to the camera. Everything else is
  denied (``default_permission: deny``), so a process with a valid certificate but another
  identity can neither inject nor read;
- per-target scopes (:class:`Scope`): the same rules for named targets only, each group
  with its own cameras and estimators, and each estimator's liveliness tokens limited to
  its own estimator ids (``lab --scope``).

Certificates here are ECDSA P-256, made with the ``cryptography`` package: good for tests
(``make_lab`` in a temporary directory) and for a small lab (``python -m relnav.security
lab DIR --host 10.0.0.1``); ``docs/security.md`` also gives the same recipe with openssl.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as _dt
import ipaddress
import json
import os
import sys
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

#: Identities (certificate common names) the default policy knows.
CAMERA = "camera"
ESTIMATOR = "estimator"
ROUTER = "router"
PREFIX = "relnav"


def _x509() -> Any:
    try:
        from cryptography import x509
    except ImportError as e:  # pragma: no cover - a dependency of the package
        raise RuntimeError("relnav.security needs the `cryptography` package (pip install cryptography)") from e
    return x509


@dataclasses.dataclass(frozen=True)
class Credential:
    """A certificate and its private key, as PEM files on disk."""

    identity: str
    certificate: Path
    private_key: Path


class CertificateAuthority:
    """A self-signed CA that issues certificates whose common name is a process identity."""

    def __init__(self, key: Any, cert: Any) -> None:
        self.key = key
        self.cert = cert

    @classmethod
    def create(cls, name: str = "relnav lab CA", *, valid_days: int = 30) -> "CertificateAuthority":
        x509 = _x509()
        from cryptography.hazmat.primitives import hashes
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import NameOID

        if valid_days < 1:
            raise ValueError(f"valid_days must be >= 1, got {valid_days}")
        key = ec.generate_private_key(ec.SECP256R1())
        subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)])
        now = _dt.datetime.now(_dt.timezone.utc)
        ski = x509.SubjectKeyIdentifier.from_public_key(key.public_key())
        cert = (
            x509.CertificateBuilder()
            .subject_name(subject)
            .issuer_name(subject)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - _dt.timedelta(minutes=5))
            .not_valid_after(now + _dt.timedelta(days=valid_days))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(
                x509.KeyUsage(
                    digital_signature=True, content_commitment=False, key_encipherment=False, data_encipherment=False,
                    key_agreement=False, key_cert_sign=True, crl_sign=True, encipher_only=False, decipher_only=False,
                ),
                critical=True,
            )
            .add_extension(ski, critical=False)
            .sign(key, hashes.SHA256())
        )
        return cls(key, cert)

    def issue(
        self,
        identity: str,
        *,
        client: bool = True,
        server: bool = False,
        ips: Sequence[str] = (),
        dns: Sequence[str] = (),
        valid_days: int = 30,
    ) -> tuple[Any, Any]:
        """A (key, certificate) pair for ``identity`` (the common name).

        ``client``: the ``clientAuth`` extended key usage (needed to connect with mutual
        TLS); ``server``: ``serverAuth`` (needed to listen). ``ips``/``dns``: the subject
        alternative names a server is reached by (connecting by IP needs the IP here)."""
        x509 = _x509()
        from cryptography.hazmat.primitives import hashes
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

        if not identity or any(c in identity for c in "/*$?#,=\n"):
            raise ValueError(f"identity {identity!r}: must be a plain non-empty name")
        if not (client or server):
            raise ValueError(f"certificate for {identity!r}: needs client and/or server use")
        if server and not (ips or dns):
            raise ValueError(f"server certificate for {identity!r}: give the IPs or DNS names it is reached by")
        sans: list[Any] = []
        for ip in ips:
            try:
                sans.append(x509.IPAddress(ipaddress.ip_address(ip)))
            except ValueError:
                raise ValueError(f"certificate for {identity!r}: {ip!r} is not an IP address") from None
        sans += [x509.DNSName(d) for d in dns]
        key = ec.generate_private_key(ec.SECP256R1())
        now = _dt.datetime.now(_dt.timezone.utc)
        usages = ([ExtendedKeyUsageOID.CLIENT_AUTH] if client else []) + ([ExtendedKeyUsageOID.SERVER_AUTH] if server else [])
        b = (
            x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, identity)]))
            .issuer_name(self.cert.subject)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - _dt.timedelta(minutes=5))
            .not_valid_after(now + _dt.timedelta(days=valid_days))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(
                x509.KeyUsage(
                    digital_signature=True, content_commitment=False, key_encipherment=False, data_encipherment=False,
                    key_agreement=False, key_cert_sign=False, crl_sign=False, encipher_only=False, decipher_only=False,
                ),
                critical=True,
            )
            .add_extension(x509.ExtendedKeyUsage(usages), critical=False)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
            .add_extension(
                x509.AuthorityKeyIdentifier.from_issuer_public_key(self.key.public_key()), critical=False
            )
        )
        if sans:
            b = b.add_extension(x509.SubjectAlternativeName(sans), critical=False)
        return key, b.sign(self.key, hashes.SHA256())

    # -- files ---------------------------------------------------------------------------

    def save(self, directory: str | os.PathLike[str], name: str = "ca") -> tuple[Path, Path]:
        """Write ``<name>.crt`` and ``<name>.key`` (mode 600) into ``directory``."""
        d = Path(directory)
        return _write_pem(d / f"{name}.crt", self.cert), _write_key(d / f"{name}.key", self.key)

    def issue_to(self, directory: str | os.PathLike[str], identity: str, *, name: str | None = None, **kw: Any) -> Credential:
        """Issue a certificate (see :meth:`issue`) and write ``<name>.crt``/``<name>.key``
        (``name`` defaults to the identity)."""
        key, cert = self.issue(identity, **kw)
        d = Path(directory)
        stem = name or identity
        return Credential(identity, _write_pem(d / f"{stem}.crt", cert), _write_key(d / f"{stem}.key", key))


def _write_pem(path: Path, cert: Any) -> Path:
    from cryptography.hazmat.primitives import serialization

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    os.replace(tmp, path)
    return path


def _write_key(path: Path, key: Any) -> Path:
    from cryptography.hazmat.primitives import serialization

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    data = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption())
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.replace(tmp, path)
    return path


def certificate_info(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Common name, extended key usages, SAN IPs/DNS names and validity of a PEM certificate."""
    x509 = _x509()
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    cert = x509.load_pem_x509_certificate(Path(path).read_bytes())
    cn = [a.value for a in cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)]
    out: dict[str, Any] = {"common_name": cn[0] if cn else None, "client_auth": False, "server_auth": False, "ips": [], "dns": []}
    try:
        eku = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        out["client_auth"] = ExtendedKeyUsageOID.CLIENT_AUTH in eku
        out["server_auth"] = ExtendedKeyUsageOID.SERVER_AUTH in eku
    except x509.ExtensionNotFound:
        pass
    try:
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        out["ips"] = [str(i) for i in san.get_values_for_type(x509.IPAddress)]
        out["dns"] = list(san.get_values_for_type(x509.DNSName))
    except x509.ExtensionNotFound:
        pass
    out["not_after"] = cert.not_valid_after_utc.isoformat()
    return out


# ---------------------------------------------------------------------------------------
# A lab: CA + router + camera + estimator
# ---------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Lab:
    """The files of a lab made by :func:`make_lab`."""

    directory: Path
    ca: Path
    credentials: Mapping[str, Credential]

    def credential(self, name: str) -> Credential:
        try:
            return self.credentials[name]
        except KeyError:
            raise KeyError(f"no credential {name!r} in {self.directory} (have {sorted(self.credentials)})") from None

    @classmethod
    def load(cls, directory: str | os.PathLike[str]) -> "Lab":
        """A lab directory written earlier (``ca.crt`` and ``<name>.crt``/``<name>.key`` pairs)."""
        d = Path(directory)
        ca = d / "ca.crt"
        if not ca.is_file():
            raise FileNotFoundError(f"{d}: no ca.crt (make one with `python -m relnav.security lab {d}`)")
        creds = {}
        for crt in sorted(d.glob("*.crt")):
            if crt.stem == "ca":
                continue
            key = crt.with_suffix(".key")
            if key.is_file():
                creds[crt.stem] = Credential(certificate_info(crt)["common_name"], crt, key)
        return cls(d, ca, creds)


def make_lab(
    directory: str | os.PathLike[str],
    *,
    router_ips: Sequence[str] = ("127.0.0.1",),
    router_dns: Sequence[str] = ("localhost",),
    identities: Iterable[str] = (CAMERA, ESTIMATOR),
    valid_days: int = 30,
    keep_ca_key: bool = True,
) -> Lab:
    """A fresh CA and certificates: ``router`` (server + client use, SAN = ``router_ips`` and
    ``router_dns``) and one client certificate per identity, written into ``directory``.

    ``keep_ca_key=False`` drops the CA's private key after issuing (nothing more can be
    signed with it: the safest choice for a throwaway lab)."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    ca = CertificateAuthority.create(valid_days=valid_days)
    ca_crt, ca_key = ca.save(d)
    if not keep_ca_key:
        ca_key.unlink()
    creds = {ROUTER: ca.issue_to(d, ROUTER, client=True, server=True, ips=router_ips, dns=router_dns, valid_days=valid_days)}
    for ident in identities:
        creds[ident] = ca.issue_to(d, ident, client=True, valid_days=valid_days)
    return Lab(d, ca_crt, creds)


# ---------------------------------------------------------------------------------------
# Zenoh configuration
# ---------------------------------------------------------------------------------------


def tls_listen(ca: str | os.PathLike[str], cred: Credential, *, mtls: bool = True) -> dict[str, Any]:
    """The ``transport.link.tls`` section of a node that listens on ``tls/`` endpoints."""
    return {
        "root_ca_certificate": str(ca),
        "listen_certificate": str(cred.certificate),
        "listen_private_key": str(cred.private_key),
        "enable_mtls": bool(mtls),
        # a router also connects (to other routers) with the same identity
        "connect_certificate": str(cred.certificate),
        "connect_private_key": str(cred.private_key),
        "verify_name_on_connect": True,
    }


def tls_connect(ca: str | os.PathLike[str], cred: Credential | None, *, verify_name: bool = True) -> dict[str, Any]:
    """The ``transport.link.tls`` section of a node that connects to a ``tls/`` endpoint
    (``cred=None``: no client certificate, which a mutual-TLS router refuses)."""
    out: dict[str, Any] = {"root_ca_certificate": str(ca), "verify_name_on_connect": bool(verify_name)}
    if cred is not None:
        out.update(connect_certificate=str(cred.certificate), connect_private_key=str(cred.private_key), enable_mtls=True)
    return out


@dataclasses.dataclass(frozen=True)
class Scope:
    """Who may do what for some targets: the unit of the access-control policy.

    ``targets``: target ids, or ``"*"`` for every target; ``camera``: the identities that
    own them (put their poses and control messages, read their estimates); ``estimator``:
    the identities that serve them (read their poses and control messages, put their
    estimates); ``estimator_ids``: the estimator ids (``--id``) those estimators may declare
    liveliness tokens for (``<prefix>/estimator/<id>`` and ``<prefix>/estimator/<id>/*``),
    or ``"*"``. An estimator serving a scope of named targets must subscribe to exactly
    those (``relnav-estimator --target NAME`` for each): a subscription broader than what the
    policy allows (``<prefix>/*/camera/pose``) is denied whole."""

    targets: Sequence[str] = ("*",)
    camera: Sequence[str] = (CAMERA,)
    estimator: Sequence[str] = (ESTIMATOR,)
    estimator_ids: Sequence[str] = ("*",)

    def __post_init__(self) -> None:
        for what in ("targets", "camera", "estimator", "estimator_ids"):
            items = getattr(self, what)
            if isinstance(items, str) or not items:
                raise ValueError(f"Scope.{what}: a non-empty list of names (an empty one would match everyone), got {items!r}")
            for name in items:
                if name != "*" and (not name or any(c in name for c in "/*$?#")):
                    raise ValueError(f"Scope.{what}: {name!r} is not a plain name (or '*')")


def acl_policy(
    prefix: str = PREFIX,
    *,
    camera: Sequence[str] = (CAMERA,),
    estimator: Sequence[str] = (ESTIMATOR,),
    readers: Sequence[str] = (),
    scopes: Sequence[Scope] | None = None,
) -> dict[str, Any]:
    """The router's ``access_control`` section (deny by default).

    ``scopes`` (:class:`Scope`): per group of targets, the cameras that own them and the
    estimators that serve them; a target's poses reach only its estimators, its control
    keys take puts only from its cameras, its estimates go only to its cameras (and
    ``readers``), and an estimator may declare liveliness tokens only for its own estimator
    ids. Without ``scopes``, one scope of every target for ``camera`` and ``estimator``.
    ``readers``: identities that may only read estimates, of every target (a monitor). Each
    right is granted on both sides of the router: *ingress* (the node may send it to the
    router) and *egress* (the router may forward it to the node); a declaration broader than
    these key expressions (e.g. a subscription to ``relnav/**``) is denied."""
    if not prefix or any(c in prefix for c in "*$?#") or prefix.endswith("/"):
        raise ValueError(f"prefix {prefix!r}: must be a plain key expression")
    if scopes is None:
        scopes = [Scope(camera=tuple(camera), estimator=tuple(estimator))]
    if not scopes:
        raise ValueError("scopes: at least one scope is needed")

    def rule(rid: str, messages: list[str], flows: list[str], keys: list[str]) -> dict[str, Any]:
        return {"id": rid, "messages": messages, "flows": flows, "permission": "allow", "key_exprs": keys}

    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    live = [f"{prefix}/estimator/**"]
    for i, sc in enumerate(scopes):
        pose = [f"{prefix}/{t}/{leaf}" for t in sc.targets for leaf in ("camera/pose", "control")]
        est = [f"{prefix}/{t}/estimate/**" for t in sc.targets]
        tokens = [f"{prefix}/estimator/{e}{tail}" for e in sc.estimator_ids for tail in ("", "/*")]
        tag = f"s{i}_"
        camera_rules = [
            # the simulator's side
            rule(f"{tag}camera_puts_poses", ["put"], ["ingress"], pose),
            rule(f"{tag}camera_sees_pose_subscribers", ["declare_subscriber"], ["egress"], pose),
            rule(f"{tag}camera_reads_estimates", ["declare_subscriber"], ["ingress"], est),
            rule(f"{tag}camera_receives_estimates", ["put"], ["egress"], est),
            rule(f"{tag}camera_watches_estimator", ["declare_liveliness_subscriber", "liveliness_query"], ["ingress"], live),
            rule(f"{tag}camera_sees_estimator", ["liveliness_token"], ["egress"], live),
        ]
        estimator_rules = [
            # the estimator's side
            rule(f"{tag}estimator_reads_poses", ["declare_subscriber"], ["ingress"], pose),
            rule(f"{tag}estimator_receives_poses", ["put"], ["egress"], pose),
            rule(f"{tag}estimator_puts_estimates", ["put"], ["ingress"], est),
            rule(f"{tag}estimator_sees_estimate_subscribers", ["declare_subscriber"], ["egress"], est),
            rule(f"{tag}estimator_declares_liveliness", ["liveliness_token"], ["ingress"], tokens),
        ]
        rules += camera_rules + estimator_rules
        subjects += [
            {"id": f"{tag}camera", "cert_common_names": list(sc.camera)},
            {"id": f"{tag}estimator", "cert_common_names": list(sc.estimator)},
        ]
        policies += [
            {"id": f"{tag}camera", "subjects": [f"{tag}camera"], "rules": [r["id"] for r in camera_rules]},
            {"id": f"{tag}estimator", "subjects": [f"{tag}estimator"], "rules": [r["id"] for r in estimator_rules]},
        ]
    if readers:
        all_est = [f"{prefix}/*/estimate/**"]
        rules += [
            rule("readers_read_estimates", ["declare_subscriber"], ["ingress"], all_est),
            rule("readers_receive_estimates", ["put"], ["egress"], all_est),
        ]
        subjects.append({"id": "readers", "cert_common_names": list(readers)})
        policies.append({"id": "readers", "subjects": ["readers"], "rules": ["readers_read_estimates", "readers_receive_estimates"]})
    for sub in subjects:
        if not sub["cert_common_names"]:
            raise ValueError(f"{sub['id']}: at least one identity is needed (an empty list would match everyone)")
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def router_config(
    lab: Lab,
    listen: Sequence[str],
    *,
    acl: Mapping[str, Any] | None | bool = True,
    prefix: str = PREFIX,
    credential: str = ROUTER,
    extra: Mapping[str, Any] | None = None,
    scopes: Sequence[Scope] | None = None,
) -> dict[str, Any]:
    """A router listening on ``listen`` (``tls/<ip>:<port>``) with mutual TLS and the ACL
    (``acl=True``: :func:`acl_policy` for ``prefix`` and ``scopes``; a dict: that section;
    ``False``/``None``: none)."""
    protocols = _secure_protocols(listen, "listen")
    c: dict[str, Any] = {
        "mode": "router",
        "listen": {"endpoints": list(listen)},
        "connect": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"protocols": protocols, "tls": tls_listen(lab.ca, lab.credential(credential)), "tx": SECURE_TX, "rx": SECURE_RX}},
    }
    if acl is True:
        c["access_control"] = acl_policy(prefix, scopes=scopes)
    elif acl:
        c["access_control"] = dict(acl)
    return _merge(c, extra or {})


def client_config(
    lab: Lab,
    credential: str | None,
    connect: Sequence[str],
    *,
    mode: str = "client",
    extra: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """A client (estimator or simulator) of a TLS router at ``connect`` with the
    certificate ``credential`` (a name in the lab; ``None``: none)."""
    protocols = _secure_protocols(connect, "connect")
    cred = lab.credential(credential) if credential is not None else None
    c: dict[str, Any] = {
        "mode": mode,
        "connect": {"endpoints": list(connect)},
        "listen": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"protocols": protocols, "tls": tls_connect(lab.ca, cred), "tx": SECURE_TX, "rx": SECURE_RX}},
    }
    return _merge(c, extra or {})


#: The secure link protocols: both carry TLS 1.3 with the same certificates and
#: ``transport.link.tls`` settings (QUIC over UDP, TLS over TCP).
SECURE_PROTOCOLS = ("quic", "tls")
#: What a lab's configs and ``estimator_bus(secure=...)`` use unless told otherwise.
DEFAULT_TRANSPORT = "quic"
#: Transmit queue of every secure link: 16 batches of the data priority instead of Zenoh's 2.
#: A QUIC link that loses datagrams to a busy receiver (UDP has no back-pressure) slows
#: down for a moment; with 2 batches the queue is full at once, a blocking put then stalls
#: the router's links and Zenoh closes them after 5 s (docs/security.md, "QUIC or TLS").
SECURE_TX = {"queue": {"size": {"data": 16}}}
#: Receive side of every secure link: a fragmented message above 64 KiB is dropped while it
#: is reassembled (Zenoh's default would buffer up to 1 GiB); no relnav message is longer
#: than 1 576 bytes (``relnav.bus.session.MAX_MESSAGE_SIZE``).
SECURE_RX = {"max_message_size": 65536}


def _secure_protocols(endpoints: Sequence[str], what: str) -> list[str]:
    """The protocols of ``endpoints`` (which must all be secure); the only ones the node
    will use (``transport.link.protocols``), so nothing falls back to plain TCP."""
    if not endpoints:
        raise ValueError(f"{what}: at least one tls/<host>:<port> or quic/<host>:<port> endpoint is needed")
    bad = [e for e in endpoints if e.split("/", 1)[0] not in SECURE_PROTOCOLS]
    if bad:
        raise ValueError(f"{what} endpoints {bad}: a secure run uses tls/ or quic/ endpoints only")
    return sorted({e.split("/", 1)[0] for e in endpoints})


def _merge(base: dict[str, Any], extra: Mapping[str, Any]) -> dict[str, Any]:
    for k, v in extra.items():
        if isinstance(v, Mapping) and isinstance(base.get(k), dict):
            base[k] = _merge(dict(base[k]), v)
        else:
            base[k] = v
    return base


def write_config(path: str | os.PathLike[str], config: Mapping[str, Any]) -> Path:
    """Write a Zenoh configuration (JSON, which is valid JSON5) atomically; returns the path."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(json.dumps(config, indent=2) + "\n")
    os.replace(tmp, p)
    return p


def write_lab_configs(
    lab: Lab, router_endpoint: str, *, listen: Sequence[str] | None = None, prefix: str = PREFIX,
    scopes: Sequence[Scope] | None = None,
) -> dict[str, Path]:
    """``router.json5``, ``estimator.json5`` and ``camera.json5`` in the lab directory: the
    router listening on ``listen`` (default: ``router_endpoint``) with the ACL (``scopes``:
    per-target, see :func:`acl_policy`); estimator and camera (simulator) connecting to
    ``router_endpoint``, and a ``<name>.json5`` client config for every other identity a
    scope names."""
    d = lab.directory
    names = {n for sc in scopes or () for n in (*sc.camera, *sc.estimator)} - {ESTIMATOR, CAMERA}
    extra = {n: write_config(d / f"{n}.json5", client_config(lab, n, [router_endpoint])) for n in sorted(names) if n in lab.credentials}
    return {
        **extra,
        "router": write_config(d / "router.json5", router_config(lab, listen or [router_endpoint], prefix=prefix, scopes=scopes)),
        "estimator": write_config(d / "estimator.json5", client_config(lab, ESTIMATOR, [router_endpoint])),
        "camera": write_config(d / "camera.json5", client_config(lab, CAMERA, [router_endpoint])),
    }


# ---------------------------------------------------------------------------------------
# Command line: python -m relnav.security lab DIR
# ---------------------------------------------------------------------------------------


def parse_scope(text: str) -> Scope:
    """``TARGETS:CAMERAS:ESTIMATORS[:ESTIMATOR_IDS]``, each a comma-separated list (``*``
    for every target or id), e.g. ``ta,tb:camera-a:estimator-a:lab-a``."""
    parts = text.split(":")
    if len(parts) not in (3, 4) or not all(parts):
        raise ValueError(f"--scope {text!r}: expected TARGETS:CAMERAS:ESTIMATORS[:ESTIMATOR_IDS]")
    lists = [tuple(p.split(",")) for p in parts] + ([("*",)] if len(parts) == 3 else [])
    return Scope(targets=lists[0], camera=lists[1], estimator=lists[2], estimator_ids=lists[3])


def _cmd_lab(args: argparse.Namespace) -> int:
    d = Path(args.directory)
    if (d / "ca.crt").exists() and not args.force:
        raise FileExistsError(f"{d}: already holds a CA (ca.crt); use another directory or --force")
    hosts = args.host or ["127.0.0.1"]
    for h in hosts:
        ipaddress.ip_address(h)  # a clear ValueError for a name that is not an IP
    scopes = [parse_scope(t) for t in args.scope or []] or None
    names = [CAMERA, ESTIMATOR] + sorted({n for sc in scopes or () for n in (*sc.camera, *sc.estimator)} - {CAMERA, ESTIMATOR})
    lab = make_lab(d, router_ips=hosts, router_dns=args.dns or ["localhost"], identities=names, valid_days=args.days,
                   keep_ca_key=not args.drop_ca_key)
    port = args.port
    ep = f"{args.transport}/{hosts[0]}:{port}"
    listen = [f"{args.transport}/{args.listen_host}:{port}"] if args.listen_host else [ep]
    files = write_lab_configs(lab, ep, listen=listen, prefix=args.prefix, scopes=scopes)
    print(f"lab in {d}: CA ca.crt; certificates " + ", ".join(f"{c.certificate.name} (CN={c.identity})" for c in lab.credentials.values()))
    for role, p in files.items():
        print(f"  {role}: {p}")
    print(f"router endpoint: {ep}")
    return 0


def _cmd_show(args: argparse.Namespace) -> int:
    for p in args.certificate:
        print(f"{p}: {json.dumps(certificate_info(p))}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m relnav.security", description="certificates and Zenoh configs for secure relnav runs")
    sub = p.add_subparsers(dest="command", required=True)
    q = sub.add_parser("lab", help="make a CA, certificates (router, camera, estimator) and Zenoh configs in DIR")
    q.add_argument("directory")
    q.add_argument("--host", action="append", metavar="IP", help="IP the router is reached at (repeatable; first one is the endpoint); default 127.0.0.1")
    q.add_argument("--dns", action="append", metavar="NAME", help="DNS name of the router (repeatable); default localhost")
    q.add_argument("--port", type=int, default=7447, help="the router's port in the configs' endpoints (default 7447)")
    q.add_argument("--scope", action="append", metavar="TARGETS:CAMERAS:ESTIMATORS[:IDS]",
                   help="per-target access (repeatable): e.g. ta,tb:camera-a:estimator-a:lab-a; certificates are issued "
                        "for the identities it names; default: one scope of every target for camera and estimator")
    q.add_argument("--listen-host", help="address the router listens on (e.g. 0.0.0.0); default the first --host")
    q.add_argument("--transport", choices=SECURE_PROTOCOLS, default=DEFAULT_TRANSPORT,
                   help=f"link protocol of the endpoints in the configs (default {DEFAULT_TRANSPORT}; see docs/security.md)")
    q.add_argument("--prefix", default=PREFIX)
    q.add_argument("--days", type=int, default=30, help="validity of the certificates (days)")
    q.add_argument("--drop-ca-key", action="store_true", help="delete the CA's private key once the certificates are issued")
    q.add_argument("--force", action="store_true", help="overwrite a lab already in DIR")
    q.set_defaults(func=_cmd_lab)
    s = sub.add_parser("show", help="print common name, key usages and SANs of certificates")
    s.add_argument("certificate", nargs="+")
    s.set_defaults(func=_cmd_show)
    args = p.parse_args(argv)
    try:
        return int(args.func(args))
    except (ValueError, OSError) as e:
        print(f"relnav.security: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
