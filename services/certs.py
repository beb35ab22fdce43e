"""``pft certs DIR``: a certificate authority and one certificate per role, made with the ``openssl`` command.

The ``cryptography`` package is not part of pft's environment and ``openssl``
ships with every Linux and macOS, so certificates are made by running it
(elliptic-curve P-256 keys, SHA-256 signatures). The certificate's common
name (CN) is the identity the router's access rules (:mod:`services.access`)
know: ``router``, ``library``, ``learner``, ``recognizer``, ``viewer``,
``operator``, ``supervisor`` and ``driver.{robot}`` for each robot named, a
driver certificate being good for that one robot's topics only. Every
certificate names the hosts given (default ``localhost`` and ``127.0.0.1``)
so a client may check the router's name. Private keys are written 0600; the
CA key stays in DIR to sign more roles later (keep it offline in production).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import Iterable, Sequence

from . import keys

ROLES = ("router", "library", "learner", "recognizer", "executor", "viewer", "operator", "supervisor")
DRIVER = "driver"
HOSTS = ("localhost", "127.0.0.1")
DAYS = 825                  # the longest validity TLS clients commonly accept
CA_CN = "pft-ca"


class CertError(RuntimeError):
    """openssl is missing or refused; the message carries its output."""


def driver_cn(robot: str) -> str:
    """``driver.{robot}``: the CN of the certificate that may publish ``robot``'s state and status."""
    return f"{DRIVER}.{keys.check_name(robot, 'robot')}"


def robot_of(cn: str) -> str | None:
    """The robot of a ``driver.{robot}`` CN, or None for another role."""
    prefix = DRIVER + "."
    return cn[len(prefix):] if cn.startswith(prefix) and len(cn) > len(prefix) else None


def _openssl(*args: str, cwd: Path) -> None:
    exe = shutil.which("openssl")
    if exe is None:
        raise CertError("openssl: not found on PATH (install OpenSSL to make certificates)")
    done = subprocess.run([exe, *args], cwd=cwd, capture_output=True, text=True)
    if done.returncode != 0:
        raise CertError(f"openssl {args[0]}: {done.stderr.strip() or done.stdout.strip()}")


def _san(hosts: Sequence[str]) -> str:
    def one(h: str) -> str:
        return f"IP:{h}" if h.replace(".", "").isdigit() or ":" in h else f"DNS:{h}"
    return ",".join(one(h) for h in hosts)


def make_ca(out: Path, days: int = DAYS) -> None:
    """``ca.pem`` and ``ca.key`` in ``out`` (kept if both exist, so more roles can be signed later)."""
    if (out / "ca.pem").exists() and (out / "ca.key").exists():
        return
    _openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
             "-keyout", "ca.key", "-out", "ca.pem", "-days", str(days), "-subj", f"/CN={CA_CN}", cwd=out)
    os.chmod(out / "ca.key", 0o600)


def make_cert(out: Path, cn: str, hosts: Sequence[str] = HOSTS, days: int = DAYS) -> None:
    """``{cn}.pem`` and ``{cn}.key`` signed by the CA in ``out``, for TLS clients and servers alike."""
    with tempfile.TemporaryDirectory() as tmp:
        ext = Path(tmp) / "ext.cnf"
        ext.write_text(f"subjectAltName={_san(hosts)}\nextendedKeyUsage=serverAuth,clientAuth\n"
                       "basicConstraints=CA:FALSE\nkeyUsage=digitalSignature\n")
        csr = Path(tmp) / "req.csr"
        _openssl("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes", "-keyout",
                 f"{cn}.key", "-out", str(csr), "-subj", f"/CN={cn}", cwd=out)
        os.chmod(out / f"{cn}.key", 0o600)
        _openssl("x509", "-req", "-in", str(csr), "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial",
                 "-out", f"{cn}.pem", "-days", str(days), "-extfile", str(ext), cwd=out)


def create(out: str | Path, robots: Iterable[str] = (), *, roles: Sequence[str] = ROLES,
           hosts: Sequence[str] = HOSTS, days: int = DAYS) -> list[str]:
    """The CA and a certificate for every role and every robot's driver in ``out``; returns the CNs made."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cns = [*roles, *(driver_cn(r) for r in robots)]
    make_ca(out, days)
    for cn in cns:
        make_cert(out, cn, hosts, days)
    return cns


def common_names(directory: str | Path) -> list[str]:
    """The CNs with a certificate and key in ``directory`` (from the file names ``{cn}.pem``/``{cn}.key``)."""
    d = Path(directory)
    return sorted(p.stem for p in d.glob("*.pem") if p.stem != "ca" and (d / f"{p.stem}.key").exists())
