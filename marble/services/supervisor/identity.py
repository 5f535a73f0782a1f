"""Who each child of ``marble up`` is on a secured bus: its own certificate, by role (deploy/zenoh/acl/README.md).

``marble up --tls-dir DIR`` hands every child the certificate of its role from DIR (as made by
``deploy/zenoh/tls/make-certs.sh DIR router plant axis0 axis1 axis2 perception supervisor dashboard``), so each
node's ACL knows who is talking to it; ``--zenoh-config`` (e.g. that ACL) goes to every child as well.
"""

from __future__ import annotations

from pathlib import Path

SERVICE_ROLES = ("router", "plant", "axis0", "axis1", "axis2", "perception", "supervisor")
DASHBOARD_ROLE = "dashboard"


def tls_files(tls_dir: Path, role: str) -> tuple[Path, Path, Path]:
    """(CA certificate, the role's certificate, its key)."""
    return tls_dir / "ca.pem", tls_dir / f"{role}.pem", tls_dir / f"{role}.key"


def missing_tls_files(tls_dir: Path, roles: tuple[str, ...]) -> list[Path]:
    return [p for role in roles for p in tls_files(tls_dir, role)[1:] if not p.is_file()] + (
        [] if (tls_dir / "ca.pem").is_file() else [tls_dir / "ca.pem"])


def child_bus_args(role: str, tls_dir: Path | None, zenoh_config: str | None) -> list[str]:
    """The security options of one child (none when security is off)."""
    args = ["--zenoh-config", zenoh_config] if zenoh_config else []
    if tls_dir is not None:
        ca, cert, key = tls_files(tls_dir, role)
        args += ["--tls-ca", str(ca), "--tls-cert", str(cert), "--tls-key", str(key)]
    return args
