"""Who may say what on the stack's Zenoh: mutual TLS identities and the access-control list.

Every OS process of a deployment (and the launcher, and `user`: a tool that sends walking
targets) has its own X.509 certificate, signed by the deployment's CA, with the process name
as its common name. Zenoh links are TLS with client authentication (mTLS): a session without
a certificate from this CA cannot connect at all. Each process holds only its own private key
and the CA certificate; the CA key never leaves `wblc-hil deploy keys` (per-run keys made by
`up` are signed by a CA whose key is never written).

Why mTLS and not Zenoh's user/password: with usrpwd every peer of a full mesh must hold the
password dictionary of the peers that connect to it, i.e. everybody's passwords, so any
process could pose as any other. With certificates a process can only prove its own name.

The access-control list (the same in every process, derived from the deployment and
`PUBLISHERS`) is enforced by each receiver on ingress, by the sender's certificate name:
- a topic's puts are accepted only from the processes that run its publishing service (only
  the wblc's process puts joint/command, only the bridge's joint/state, only the plant's the
  sensors and the truth, ...);
- `health/<service>`, `log/<service>` and the liveliness token `alive/<service>` only from the
  process that runs that service;
- everyone authenticated may declare subscribers, and gets every topic but those of
  `CONSUMERS` (the joint commands go only to the bridge's and the recorder's processes);
  everything else is denied.
Zenoh authenticates sessions, one per OS process: a process that runs the plant and the
bridge holds both their rights.
"""

from __future__ import annotations

import datetime
import ipaddress
import os
from collections.abc import Iterable
from pathlib import Path

from wblc_hil.services.runtime import keys as K

# topic -> the services that publish it (the one table the ACL is made from)
PUBLISHERS: dict[K.Topic, tuple[str, ...]] = {
    K.SENSORS: ("plant",),
    K.GROUND_TRUTH: ("plant",),
    K.DISTURBANCE: ("plant",),
    K.JOINT_STATE: ("bridge",),
    K.BASE_ESTIMATE: ("estimator",),
    K.PLANNER_ESTIMATE: ("estimator",),
    K.PLAN: ("planner",),
    K.PLANNER_TICK: ("planner",),
    K.JOINT_COMMAND: ("wblc", "wblc-standby"),
    K.ROBOT_INFO: ("launcher",),
    K.USER_COMMAND: ("launcher", "user"),
}
# topics delivered only to the processes that run these services: whoever else holds a
# credential never sees the command stream, so cannot learn the controller's session id
CONSUMERS: dict[K.Topic, tuple[str, ...]] = {K.JOINT_COMMAND: ("bridge", "recorder")}
TOOLS = ("launcher", "user")  # identities that are not processes of the deployment
CA_NAME = "wblc-hil deployment CA"
CA_FILE, CERT_FILE, KEY_FILE = "ca.pem", "cert.pem", "key.pem"


class SecurityError(RuntimeError):
    """Keys missing or unusable; the message names the file and what to do."""


# ---------------------------------------------------------------------------------------------
# Keys


def make_keys(
    out: Path, identities: Iterable[str], days: int = 365, keep_ca_key: bool = True
) -> Path:
    """A CA and one certificate + key per identity: `out/<identity>/{ca.pem,cert.pem,key.pem}`
    (each directory is what that process is handed), `out/ca/ca.pem` (+ `ca.key` if
    `keep_ca_key`, to add identities later). Keys are ECDSA P-256; files mode 0600."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    now = datetime.datetime.now(datetime.timezone.utc)
    begin, end = now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=days)

    def name(cn: str) -> x509.Name:
        return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca = (
        x509.CertificateBuilder()
        .subject_name(name(CA_NAME))
        .issuer_name(name(CA_NAME))
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(begin)
        .not_valid_after(end)
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                key_cert_sign=True,
                crl_sign=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .sign(ca_key, hashes.SHA256())
    )
    ca_pem = ca.public_bytes(serialization.Encoding.PEM)
    _write(out / "ca" / CA_FILE, ca_pem)
    if keep_ca_key:
        _write(out / "ca" / "ca.key", _key_pem(ca_key), secret=True)
    for ident in identities:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (
            x509.CertificateBuilder()
            .subject_name(name(ident))
            .issuer_name(ca.subject)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(begin)
            .not_valid_after(end)
            .add_extension(
                x509.SubjectAlternativeName(
                    [x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]
                ),
                critical=False,
            )
            .add_extension(
                x509.ExtendedKeyUsage(
                    [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
                ),
                critical=False,
            )
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .sign(ca_key, hashes.SHA256())
        )
        d = out / ident
        _write(d / CA_FILE, ca_pem)
        _write(d / CERT_FILE, cert.public_bytes(serialization.Encoding.PEM))
        _write(d / KEY_FILE, _key_pem(key), secret=True)
    return out


def _key_pem(key) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )


def _write(path: Path, data: bytes, secret: bool = False) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600 if secret else 0o644)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def identity_files(identity_dir: Path) -> tuple[Path, Path, Path]:
    """(CA cert, own cert, own key) of one identity directory; SecurityError if missing."""
    files = tuple(identity_dir / f for f in (CA_FILE, CERT_FILE, KEY_FILE))
    missing = [str(f) for f in files if not f.is_file()]
    if missing:
        raise SecurityError(
            f"identity {identity_dir}: missing {missing}; make keys with "
            "`wblc-hil deploy keys DIR` (or let `wblc-hil up` make them for the run)"
        )
    return files  # type: ignore[return-value]


def identities_of(processes: dict[str, list[str]]) -> list[str]:
    """Every identity of a deployment: its processes, the launcher, the user tool."""
    return [*processes, *TOOLS]


# ---------------------------------------------------------------------------------------------
# Zenoh configuration


def tls_config(identity_dir: Path) -> dict:
    """`transport/link/tls` of a process: mTLS with its own certificate for both roles."""
    ca, cert, key = identity_files(identity_dir)
    return {
        "root_ca_certificate": str(ca),
        "enable_mtls": True,
        "listen_certificate": str(cert),
        "listen_private_key": str(key),
        "connect_certificate": str(cert),
        "connect_private_key": str(key),
        "verify_name_on_connect": False,  # peers are named by certificate, not by host name
    }


def acl_config(prefix: str, processes: dict[str, list[str]]) -> dict:
    """The access-control list of a deployment (module docstring); the same in every process."""
    open_keys = [f"{prefix}/*/{t.path}" for t in K.TOPICS if t not in CONSUMERS]
    open_keys += [f"{prefix}/*/health/*", f"{prefix}/*/log/*"]
    runs: dict[str, list[str]] = {}  # service -> the identities that run it
    for proc, services in processes.items():
        for svc in services:
            runs.setdefault(svc, []).append(proc)
    for tool in TOOLS:
        runs.setdefault(tool, []).append(tool)
    rules: list[dict] = [
        {
            "id": "subscribe",
            "permission": "allow",
            "flows": ["ingress", "egress"],
            "messages": ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"],
            "key_exprs": ["**"],
        },
        {  # what a process sends is checked by the receiver; replies to liveliness queries
            "id": "send",
            "permission": "allow",
            "flows": ["egress"],
            "messages": ["put"],
            "key_exprs": open_keys,
        },
        {
            "id": "send liveliness",
            "permission": "allow",
            "flows": ["egress"],
            "messages": ["liveliness_token", "reply"],
            "key_exprs": ["**"],
        },
        {
            "id": "liveliness replies",
            "permission": "allow",
            "flows": ["ingress"],
            "messages": ["reply"],
            "key_exprs": [f"{prefix}/*/alive/*"],
        },
    ]
    policies: list[dict] = [
        {
            "rules": ["subscribe", "send", "send liveliness", "liveliness replies"],
            "subjects": ["everyone"],
        }
    ]
    subjects: list[dict] = [{"id": "everyone"}]
    for topic, services in CONSUMERS.items():
        idents = sorted({i for svc in services for i in runs.get(svc, [])})
        rid = f"deliver {topic.path}"
        rules.append(
            {
                "id": rid,
                "permission": "allow",
                "flows": ["egress"],
                "messages": ["put"],
                "key_exprs": [f"{prefix}/*/{topic.path}"],
            }
        )
        subjects.append({"id": rid, "cert_common_names": idents})
        policies.append({"rules": [rid], "subjects": [rid]})
    grants: dict[str, list[str]] = {}  # identity -> key expressions it may put
    for topic, services in PUBLISHERS.items():
        for svc in services:
            for ident in runs.get(svc, []):
                grants.setdefault(ident, []).append(f"{prefix}/*/{topic.path}")
    for svc, idents in runs.items():
        for ident in idents:
            grants.setdefault(ident, []).extend(
                [f"{prefix}/*/health/{svc}", f"{prefix}/*/log/{svc}"]
            )
    for ident, exprs in sorted(grants.items()):
        tokens = [f"{prefix}/*/alive/{svc}" for svc, ids in runs.items() if ident in ids]
        rules.append(
            {
                "id": f"put {ident}",
                "permission": "allow",
                "flows": ["ingress"],
                "messages": ["put"],
                "key_exprs": sorted(set(exprs)),
            }
        )
        rules.append(
            {
                "id": f"alive {ident}",
                "permission": "allow",
                "flows": ["ingress"],
                "messages": ["liveliness_token"],
                "key_exprs": sorted(tokens) or [f"{prefix}/none"],
            }
        )
        subjects.append({"id": ident, "cert_common_names": [ident]})
        policies.append({"rules": [f"put {ident}", f"alive {ident}"], "subjects": [ident]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }
