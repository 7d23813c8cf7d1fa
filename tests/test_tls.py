"""`rf serve --tls`: the console and the XR page over HTTPS and the teleop websocket over WSS, checked
against the certificate the server generated (and kept: a second start reuses it)."""

from __future__ import annotations

import asyncio
import json
import os
import pathlib
import ssl
import subprocess
import sys
import time

import httpx
import pytest
import websockets

from server.threaded import free_port
from server.tls import ensure_self_signed

REPO = pathlib.Path(__file__).resolve().parent.parent
CONFIG = """
link: {type: sim, maze: MAZE, camera: {enabled: false}}
robot: {start_pose: {x_m: -1.5, y_m: 0.7, yaw_rad: 0.0}}
scene: {enabled: false}
"""


def serve(tmp_path: pathlib.Path, *extra: str) -> tuple[subprocess.Popen, int]:
    config = tmp_path / "tls.yaml"
    config.write_text(CONFIG.replace("MAZE", str(REPO / "configs" / "maze.yaml")))
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "rf.cli", "serve", "--config", str(config), "--port", str(port),
         "--viser-port", str(free_port()), *extra],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    return proc, port


def wait_up(proc: subprocess.Popen, url: str, verify: ssl.SSLContext) -> None:
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise AssertionError(f"rf serve exited {proc.returncode}: {proc.stdout.read()}")
        try:
            httpx.get(url, verify=verify, timeout=2)
            return
        except httpx.TransportError:
            time.sleep(0.2)
    raise AssertionError("rf serve --tls did not come up in 60 s")


def stop(proc: subprocess.Popen) -> None:
    proc.terminate()
    try:
        proc.wait(10)
    except subprocess.TimeoutExpired:
        proc.kill()


def test_tls_serves_console_xr_page_and_wss_with_the_generated_certificate(tmp_path) -> None:
    tls_dir = tmp_path / "tls"
    proc, port = serve(tmp_path, "--tls", "--tls-dir", str(tls_dir))
    try:
        deadline = time.monotonic() + 30
        while not (tls_dir / "rf-selfsigned.crt").is_file():
            assert proc.poll() is None and time.monotonic() < deadline, "no certificate was generated"
            time.sleep(0.1)
        trust = ssl.create_default_context(cafile=str(tls_dir / "rf-selfsigned.crt"))
        base = f"https://localhost:{port}"
        wait_up(proc, base + "/", trust)
        with httpx.Client(base_url=base, verify=trust, timeout=10) as http:
            console = http.get("/")
            assert console.status_code == 200 and "operator console" in console.text
            page = http.get("/xr/")
            assert page.status_code == 200 and "/xr/xr.js" in page.text
        with pytest.raises(httpx.ConnectError):  # an unknown self-signed certificate is refused
            httpx.get(base + "/", timeout=5)
        with pytest.raises(httpx.RemoteProtocolError):  # and plain HTTP is not served there
            httpx.get(f"http://localhost:{port}/", timeout=5)

        async def telemetry() -> dict:
            async with websockets.connect(f"wss://localhost:{port}/api/v1/teleop", ssl=trust) as ws:
                while True:
                    message = json.loads(await asyncio.wait_for(ws.recv(), 10))
                    if message["type"] == "state":
                        return message

        assert asyncio.run(telemetry())["link_state"] in ("connected", "connecting")
    finally:
        stop(proc)


def test_the_certificate_is_kept_and_reused(tmp_path) -> None:
    cert, key = ensure_self_signed("127.0.0.1", tmp_path)
    first = cert.read_bytes()
    assert oct(os.stat(key).st_mode & 0o777) == "0o600"
    again, _ = ensure_self_signed("127.0.0.1", tmp_path)
    assert again.read_bytes() == first
    other, _ = ensure_self_signed("192.168.7.9", tmp_path)  # a LAN address it does not name: a new one
    assert other.read_bytes() != first


def test_cert_without_key_is_a_one_line_error(tmp_path) -> None:
    proc, _ = serve(tmp_path, "--cert", str(tmp_path / "missing.crt"))
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 2
    assert "rf serve: --cert and --key go together" in out


def _san_ips(cert_path: pathlib.Path) -> set[str]:
    from cryptography import x509

    cert = x509.load_pem_x509_certificate(cert_path.read_bytes())
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    return {str(ip) for ip in san.get_values_for_type(x509.IPAddress)}


def test_serving_on_every_interface_names_the_lan_addresses_and_a_change_regenerates(tmp_path, monkeypatch) -> None:
    import ipaddress

    from server import lan

    addresses = [ipaddress.ip_address("192.168.7.9"), ipaddress.ip_address("2001:db8::5")]
    monkeypatch.setattr(lan, "lan_addresses", lambda: list(addresses))
    cert, _ = ensure_self_signed("0.0.0.0", tmp_path)
    assert {"192.168.7.9", "2001:db8::5", "127.0.0.1", "::1"} <= _san_ips(cert)
    first = cert.read_bytes()
    assert ensure_self_signed("0.0.0.0", tmp_path)[0].read_bytes() == first  # same addresses: kept
    addresses[0] = ipaddress.ip_address("10.1.2.3")  # a new DHCP lease
    cert, _ = ensure_self_signed("0.0.0.0", tmp_path)
    assert cert.read_bytes() != first and "10.1.2.3" in _san_ips(cert)
    assert "0.0.0.0" not in _san_ips(cert)


def test_lan_addresses_are_this_machines_non_loopback_interfaces() -> None:
    import ipaddress
    import socket as socket_module

    import psutil

    from server.lan import lan_addresses, reachable_hosts

    found = lan_addresses()
    assert all(not (a.is_loopback or a.is_link_local) for a in found)
    every = {ipaddress.ip_address(e.address.split("%")[0]) for entries in psutil.net_if_addrs().values()
             for e in entries if e.family in (socket_module.AF_INET, socket_module.AF_INET6)}
    assert set(found) == {a for a in every if not (a.is_loopback or a.is_link_local or a.is_multicast)}
    assert reachable_hosts("127.0.0.1") == ["127.0.0.1"] and reachable_hosts("::1") == ["[::1]"]
    assert reachable_hosts("robot.local") == ["robot.local"]
    expected = [f"[{a}]" if a.version == 6 else str(a) for a in found] or ["127.0.0.1"]
    assert reachable_hosts("0.0.0.0") == expected


def test_rf_serve_prints_the_console_and_headset_links_with_the_token(tmp_path) -> None:
    env = {**os.environ, "RF_TOKEN": "s3cret/+token"}
    config = tmp_path / "tls.yaml"
    config.write_text(CONFIG.replace("MAZE", str(REPO / "configs" / "maze.yaml")))
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "rf.cli", "serve", "--config", str(config), "--host", "127.0.0.1", "--port", str(port),
         "--viser-port", str(free_port())],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
    )
    lines: list[str] = []
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not any("rf serve: console" in line for line in lines):  # printed last
            line = proc.stdout.readline()
            if not line:
                break
            lines.append(line.strip())
    finally:
        stop(proc)
    assert f"rf serve: console http://127.0.0.1:{port}/?token=s3cret/%2Btoken" in lines, lines
    assert f"rf serve: headset http://127.0.0.1:{port}/xr/?token=s3cret/%2Btoken" in lines, lines
