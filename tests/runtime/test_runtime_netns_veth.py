"""Signed multicast between two network namespaces joined by a veth pair (two "hosts").

Root only: the test creates two throw-away namespaces (``unshare --net``), links them with
a veth pair created inside them, and never touches the host's own network configuration.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time

import pytest

pytestmark = [
    pytest.mark.network,
    pytest.mark.skipif(
        not hasattr(os, "geteuid")
        or os.geteuid() != 0
        or not all(shutil.which(t) for t in ("unshare", "nsenter", "ip")),
        reason="needs root, unshare, nsenter and ip to create network namespaces",
    ),
]

KEY_HEX = "11" * 32
PORT = 14651

RECEIVER = f"""
import asyncio, json, sys
from encircle.runtime.security import Authenticator
from encircle.runtime.transport import MulticastConfig, MulticastTransport
got = []
async def main():
    cfg = MulticastConfig(port={PORT}, interface="10.77.0.2", ttl=1)
    t = MulticastTransport(cfg, Authenticator(bytes.fromhex("{KEY_HEX}")),
                           lambda o, now: got.append(o.payload))
    await t.start()
    print("ready", flush=True)
    for _ in range(60):  # at most 6 s
        if len(got) >= 20:
            break
        await asyncio.sleep(0.1)
    await asyncio.sleep(0.3)
    t.close()
    print(json.dumps({{"accepted": len(got), "rejected": t.auth.rejected_total}}), flush=True)
asyncio.run(main())
"""

SENDER = f"""
import asyncio
from encircle.runtime.security import Authenticator
from encircle.runtime.transport import MulticastConfig, MulticastTransport
async def main():
    cfg = MulticastConfig(port={PORT}, interface="10.77.0.1", ttl=1)
    good = MulticastTransport(cfg, Authenticator(bytes.fromhex("{KEY_HEX}")))
    evil = MulticastTransport(cfg, Authenticator(bytes(32)))
    await good.start(); await evil.start()
    for i in range(20):
        good.send(b"hello %d" % i)
        if i % 4 == 0:
            evil.send(b"forged")
        await asyncio.sleep(0.02)
    good.close(); evil.close()
asyncio.run(main())
"""


def _ns(pid: int, *cmd: str) -> list[str]:
    return ["nsenter", "-t", str(pid), "-n", *cmd]


def test_multicast_across_two_namespaces() -> None:
    holders = [subprocess.Popen(["unshare", "--net", "sleep", "60"]) for _ in range(2)]
    receiver: subprocess.Popen[str] | None = None
    try:
        time.sleep(0.2)
        a, b = (h.pid for h in holders)
        setup = [
            _ns(
                a,
                "ip",
                "link",
                "add",
                "encA",
                "type",
                "veth",
                "peer",
                "name",
                "encB",
                "netns",
                str(b),
            ),
            _ns(a, "ip", "addr", "add", "10.77.0.1/24", "dev", "encA"),
            _ns(b, "ip", "addr", "add", "10.77.0.2/24", "dev", "encB"),
            _ns(a, "ip", "link", "set", "encA", "up"),
            _ns(b, "ip", "link", "set", "encB", "up"),
            _ns(a, "ip", "link", "set", "lo", "up"),
            _ns(b, "ip", "link", "set", "lo", "up"),
        ]
        for cmd in setup:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=10, check=False)
            if proc.returncode != 0 and "Operation not permitted" in proc.stderr:
                pytest.skip("network namespaces not permitted here")
            assert proc.returncode == 0, (cmd, proc.stderr)
        receiver = subprocess.Popen(
            _ns(b, sys.executable, "-c", RECEIVER), stdout=subprocess.PIPE, text=True
        )
        assert receiver.stdout is not None
        assert receiver.stdout.readline().strip() == "ready"
        subprocess.run(_ns(a, sys.executable, "-c", SENDER), timeout=30, check=True)
        out, _ = receiver.communicate(timeout=30)
        doc = json.loads(out.strip().splitlines()[-1])
        assert doc == {"accepted": 20, "rejected": 5}
    finally:
        if receiver is not None and receiver.poll() is None:
            receiver.kill()
            receiver.wait(timeout=5)
        for h in holders:
            h.kill()
            h.wait(timeout=5)
