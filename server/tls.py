"""`rf serve --tls`: HTTPS and WSS with a self-signed certificate generated once and kept.

WebXR needs a secure context, and a headset on the LAN reaches the server by address, not as
localhost. The certificate (ECDSA P-256, valid 825 days, the longest span browsers accept for a
leaf) names localhost, 127.0.0.1, ::1, this machine's host name and the address the server
listens on — for `0.0.0.0` or `::`, every LAN address of this machine (server.lan); it is kept in
`directory` (default `~/.local/share/reality-fusion/tls`) and reused while it is valid and names
those addresses (a new one when they change, e.g. another DHCP lease), so the headset's browser
accepts it once per address. `--cert/--key` serve a real certificate instead.
"""

from __future__ import annotations

import datetime
import ipaddress
import os
import pathlib
import socket
import tempfile

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID

from server import lan

VALID_DAYS = 825
CERT_NAME = "rf-selfsigned.crt"
KEY_NAME = "rf-selfsigned.key"


def default_directory() -> pathlib.Path:
    base = os.environ.get("XDG_DATA_HOME") or os.path.join(os.path.expanduser("~"), ".local", "share")
    return pathlib.Path(base) / "reality-fusion" / "tls"


def _names(host: str) -> list[x509.GeneralName]:
    dns = {"localhost", socket.gethostname()}
    ips = {ipaddress.ip_address("127.0.0.1"), ipaddress.ip_address("::1")}
    try:
        address = ipaddress.ip_address(host)
        if address.is_unspecified:  # every interface: the headset comes by one of the LAN addresses
            ips.update(lan.lan_addresses())
        else:
            ips.add(address)
    except ValueError:
        dns.add(host)
    return [x509.DNSName(d) for d in sorted(dns)] + [x509.IPAddress(i) for i in sorted(ips, key=str)]


def _usable(cert_path: pathlib.Path, host: str) -> bool:
    try:
        cert = x509.load_pem_x509_certificate(cert_path.read_bytes())
    except (OSError, ValueError):
        return False
    now = datetime.datetime.now(datetime.timezone.utc)
    if not cert.not_valid_before_utc <= now < cert.not_valid_after_utc - datetime.timedelta(days=1):
        return False
    named = set(cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value)
    return set(_names(host)) <= named


def ensure_self_signed(host: str, directory: pathlib.Path | None = None) -> tuple[pathlib.Path, pathlib.Path]:
    """(certificate, key) PEM paths: the kept pair when still usable for `host`, else a new one."""
    directory = directory or default_directory()
    cert_path, key_path = directory / CERT_NAME, directory / KEY_NAME
    if cert_path.is_file() and key_path.is_file() and _usable(cert_path, host):
        return cert_path, key_path
    directory.mkdir(parents=True, exist_ok=True)
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, f"Reality Fusion on {socket.gethostname()}")])
    now = datetime.datetime.now(datetime.timezone.utc)
    cert = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=VALID_DAYS))
        .add_extension(x509.SubjectAlternativeName(_names(host)), critical=False)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(x509.ExtendedKeyUsage([x509.oid.ExtendedKeyUsageOID.SERVER_AUTH]), critical=False)
        .sign(key, hashes.SHA256())
    )
    # The key goes to a new owner-only file (mkstemp: 0600 before it holds anything) that then
    # replaces the old one: an existing key file's wider mode (0644) does not carry over.
    fd, staged = tempfile.mkstemp(dir=directory, prefix=".rf-key-")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                      serialization.NoEncryption()))
        os.replace(staged, key_path)
    except BaseException:
        os.unlink(staged)
        raise
    cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    return cert_path, key_path
