"""The shaped link of the network benches (bench_remote_link.py, bench_uplink.py): a private
network namespace whose loopback carries one port's traffic at RATE each way.

A bench re-executes itself in a private user + network namespace (`unshare -rn`), so the shaping
touches nothing else on the machine; there the far end gets an address of its own on the
loopback (the server sees a remote peer, not one on its own loopback), and `tc` (htb) limits the
traffic from and to one port to RATE each way with a QUEUE_PACKETS-packet queue (MTU 1500). The
delay comes from a user-space proxy (tests/peers/delay_proxy.py): the kernel has no `netem` here.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import subprocess
import sys

import numpy as np

# The benches import the project and its test peers (tests/peers) from the checkout they sit in.
REPO = pathlib.Path(__file__).resolve().parent.parent
for _path in (REPO, REPO / "tests"):
    if str(_path) not in sys.path:
        sys.path.insert(0, str(_path))
RATE = "20mbit"
QUEUE_PACKETS = 100


def start(doc: str, remote_ip: str, seconds: float, quick_help: str, results_name: str) -> argparse.Namespace:
    """A shaped bench's start: into its own namespace, its arguments (--seconds per case, --quick,
    --out, default bench/results/`results_name`), and `remote_ip` on the loopback for the far end."""
    enter_namespace()
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=seconds)
    parser.add_argument("--quick", action="store_true", help=quick_help)
    parser.add_argument("--out", type=pathlib.Path, default=REPO / "bench" / "results" / results_name)
    args = parser.parse_args()
    add_remote_address(remote_ip)
    return args


def enter_namespace() -> None:
    """Re-execute this script in a private user + network namespace (once: the child sees RF_BENCH_NETNS)."""
    if os.environ.get("RF_BENCH_NETNS") != "1":
        os.execvpe("unshare", ["unshare", "-rn", sys.executable, *sys.argv], {**os.environ, "RF_BENCH_NETNS": "1"})


def add_remote_address(remote_ip: str) -> None:
    """The namespace's loopback up, with `remote_ip` on it for the far end."""
    subprocess.run("ip link set lo up".split(), check=True)
    subprocess.run(f"ip addr add {remote_ip}/32 dev lo".split(), check=True)


def shape_loopback(port: int) -> None:
    """tc on this namespace's loopback: traffic from and to `port` at RATE, the rest unshaped."""
    for cmd in (
        # Segments of one MTU: with GSO a loopback skb is up to 64 kB, and the 100-"packet" queue
        # would hold 6 MB (2.6 s at 20 Mbit/s) instead of a router's 150 kB.
        "ip link set lo mtu 1500 gso_max_size 1500 up",
        "tc qdisc add dev lo root handle 1: htb default 10",
        "tc class add dev lo parent 1: classid 1:10 htb rate 10gbit",
        f"tc class add dev lo parent 1: classid 1:20 htb rate {RATE} ceil {RATE}",
        f"tc class add dev lo parent 1: classid 1:30 htb rate {RATE} ceil {RATE}",
        f"tc qdisc add dev lo parent 1:20 pfifo limit {QUEUE_PACKETS}",
        f"tc qdisc add dev lo parent 1:30 pfifo limit {QUEUE_PACKETS}",
        f"tc filter add dev lo parent 1: protocol ip prio 1 u32 match ip sport {port} 0xffff flowid 1:20",
        f"tc filter add dev lo parent 1: protocol ip prio 1 u32 match ip dport {port} 0xffff flowid 1:30",
    ):
        subprocess.run(cmd.split(), check=True, capture_output=True)


def unshape_loopback() -> None:
    subprocess.run("tc qdisc del dev lo root".split(), check=False, capture_output=True)


def link_description(one_way_s: float) -> str:
    return (f"{RATE} each way (tc htb, {QUEUE_PACKETS}-packet queue, MTU 1500) + {2 * one_way_s * 1e3:.0f} ms "
            "round trip (delaying proxy); no loss")


def pct(values, q) -> float | None:
    """The q-th percentile of `values`, None when there are none."""
    return float(np.percentile(values, q)) if len(values) else None
