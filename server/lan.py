"""This machine's addresses on its networks: where a headset on the LAN reaches a server that
listens on every interface (`0.0.0.0` or `::`). They go into the self-signed certificate's
subjectAltName (server.tls) and into the links `rf serve` prints.
"""

from __future__ import annotations

import ipaddress
import socket

import psutil

IPAddress = ipaddress.IPv4Address | ipaddress.IPv6Address


def lan_addresses() -> list[IPAddress]:
    """Every interface address other than loopback and link-local (a browser cannot be sent to an
    `fe80::` address without its zone), IPv4 first, in a stable order."""
    found: set[IPAddress] = set()
    for addresses in psutil.net_if_addrs().values():
        for entry in addresses:
            if entry.family not in (socket.AF_INET, socket.AF_INET6):
                continue
            try:
                address = ipaddress.ip_address(entry.address.split("%")[0])
            except ValueError:
                continue
            if not (address.is_loopback or address.is_link_local or address.is_unspecified or address.is_multicast):
                found.add(address)
    return sorted(found, key=lambda a: (a.version, int(a)))


def reachable_hosts(host: str) -> list[str]:
    """The host names to give a person for a server listening on `host`: the LAN addresses for an
    unspecified address (IPv6 bracketed for a URL), else `host` itself."""
    try:
        unspecified = ipaddress.ip_address(host).is_unspecified
    except ValueError:
        return [host]
    if not unspecified:
        return [f"[{host}]" if ":" in host else host]
    hosts = [f"[{a}]" if a.version == 6 else str(a) for a in lan_addresses()]
    return hosts or ["127.0.0.1"]
