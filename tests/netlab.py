"""Real Linux network namespaces for fault-injection tests: hosts joined by a router namespace.

:class:`NetLab` creates, for one test, a router namespace and one namespace per host, each host
joined to the router by a veth pair on its own /24 of ``10.213.0.0/16`` (addresses of the test's
own choosing, inside namespaces it created: nothing else on the machine is touched), and removes
them all at the end. Faults are injected for real: a partition (``prohibit`` routes on both
sides, as a firewall would), a link cut (``ip link set ... down``) and ``tc netem`` loss and delay
on a host's link. :func:`unavailable` says why a test must skip (not root, no ``ip`` or ``tc``).

Namespace names carry a per-lab token, so parallel runs never collide.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
import uuid
from collections.abc import Sequence
from dataclasses import dataclass, field

__all__ = ["NetLab", "unavailable"]

SUBNET = "10.213"


def unavailable() -> str | None:
    """Why network-namespace tests cannot run here (``None`` if they can)."""
    if os.geteuid() != 0:
        return "needs root to create network namespaces"
    for tool in ("ip", "tc"):
        if shutil.which(tool) is None:
            return f"needs iproute2's {tool!r}"
    probe = f"cgprobe{uuid.uuid4().hex[:6]}"
    made = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if made.returncode != 0:
        return f"cannot create a network namespace: {made.stderr.strip()}"
    subprocess.run(["ip", "netns", "delete", probe], capture_output=True)
    return None


def _run(*argv: str) -> None:
    result = subprocess.run(list(argv), capture_output=True, text=True)
    if result.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)}: {result.stderr.strip()}")


@dataclass
class NetLab:
    """Hosts in their own namespaces behind one router namespace (see the module docstring)."""

    hosts: Sequence[str]
    token: str = field(default_factory=lambda: uuid.uuid4().hex[:6])
    _made: list[str] = field(default_factory=list)

    def ns(self, host: str) -> str:
        """The namespace of ``host`` (or of the router, ``"router"``)."""
        return f"cg{self.token}{host}"

    def address(self, host: str) -> str:
        """``host``'s address."""
        return f"{SUBNET}.{self.hosts.index(host) + 1}.2"

    def _veth(self, host: str) -> tuple[str, str]:
        k = self.hosts.index(host) + 1
        return f"cg{self.token}h{k}", f"cg{self.token}r{k}"

    def open(self) -> NetLab:
        """Create the namespaces, links, addresses and routes."""
        router = self.ns("router")
        _run("ip", "netns", "add", router)
        self._made.append(router)
        _run("ip", "-n", router, "link", "set", "lo", "up")
        _run("ip", "netns", "exec", router, "sysctl", "-q", "-w", "net.ipv4.ip_forward=1")
        for k, host in enumerate(self.hosts, start=1):
            name = self.ns(host)
            _run("ip", "netns", "add", name)
            self._made.append(name)
            inner, outer = self._veth(host)
            _run("ip", "link", "add", inner, "netns", name, "type", "veth", "peer", outer,
                 "netns", router)  # fmt: skip
            _run("ip", "-n", name, "link", "set", "lo", "up")
            _run("ip", "-n", name, "addr", "add", f"{SUBNET}.{k}.2/24", "dev", inner)
            _run("ip", "-n", name, "link", "set", inner, "up")
            _run("ip", "-n", router, "addr", "add", f"{SUBNET}.{k}.1/24", "dev", outer)
            _run("ip", "-n", router, "link", "set", outer, "up")
            _run("ip", "-n", name, "route", "add", "default", "via", f"{SUBNET}.{k}.1")
        return self

    def command(self, host: str, argv: Sequence[str]) -> list[str]:
        """``argv`` run inside ``host``'s namespace."""
        return ["ip", "netns", "exec", self.ns(host), *argv]

    def partition(self, side_a: Sequence[str], side_b: Sequence[str]) -> None:
        """Cut every path between the two sides (both directions), others keep theirs."""
        for a in side_a:
            for b in side_b:
                _run("ip", "-n", self.ns(a), "route", "add", "prohibit", f"{self.address(b)}/32")
                _run("ip", "-n", self.ns(b), "route", "add", "prohibit", f"{self.address(a)}/32")

    def heal(self, side_a: Sequence[str], side_b: Sequence[str]) -> None:
        """Undo :meth:`partition`."""
        for a in side_a:
            for b in side_b:
                _run("ip", "-n", self.ns(a), "route", "del", "prohibit", f"{self.address(b)}/32")
                _run("ip", "-n", self.ns(b), "route", "del", "prohibit", f"{self.address(a)}/32")

    def link(self, host: str, *, up: bool) -> None:
        """Cut (or restore) ``host``'s only link, on both ends."""
        inner, outer = self._veth(host)
        state = "up" if up else "down"
        _run("ip", "-n", self.ns(host), "link", "set", inner, state)
        _run("ip", "-n", self.ns("router"), "link", "set", outer, state)
        if up:  # a link brought back up loses its default route
            subprocess.run(
                ["ip", "-n", self.ns(host), "route", "replace", "default", "via",
                 f"{SUBNET}.{self.hosts.index(host) + 1}.1"],
                capture_output=True,
            )  # fmt: skip

    def netem(self, host: str, *, loss_pct: float = 0.0, delay_ms: float = 0.0) -> None:
        """Loss and delay on ``host``'s link, both directions (``0, 0`` removes them)."""
        inner, outer = self._veth(host)
        for ns, dev in ((self.ns(host), inner), (self.ns("router"), outer)):
            subprocess.run(["ip", "netns", "exec", ns, "tc", "qdisc", "del", "dev", dev, "root"],
                           capture_output=True)  # fmt: skip
            if loss_pct or delay_ms:
                _run("ip", "netns", "exec", ns, "tc", "qdisc", "add", "dev", dev, "root", "netem",
                     "loss", f"{loss_pct}%", "delay", f"{delay_ms}ms")  # fmt: skip

    def blackhole(self, host: str, *, on: bool) -> None:
        """Silently drop (or stop dropping) all traffic between ``host`` and the other hosts.

        Toggled at random every fraction of a second, this makes a lossy link where the kernel
        has no ``netem`` qdisc. Routes only: ``host``'s link, addresses and faults stay as they are.
        """
        action = "add" if on else "del"
        _run("ip", "-n", self.ns(host), "route", action, "blackhole", f"{SUBNET}.0.0/16")
        _run("ip", "-n", self.ns("router"), "route", action, "blackhole",
             f"{self.address(host)}/32")  # fmt: skip

    def wait_listening(self, host: str, address: str, port: int, *, timeout_s: float) -> None:
        """Wait until a TCP connection from ``host`` to ``address:port`` succeeds."""
        probe = (
            "import socket,sys\n"
            "try:\n socket.create_connection((sys.argv[1], int(sys.argv[2])), 1).close()\n"
            "except OSError:\n sys.exit(1)\n"
        )
        deadline = time.monotonic() + timeout_s
        while True:
            argv = self.command(host, [sys.executable, "-c", probe, address, str(port)])
            if subprocess.run(argv, capture_output=True).returncode == 0:
                return
            if time.monotonic() > deadline:
                raise TimeoutError(f"nothing listens on {address}:{port} after {timeout_s} s")
            time.sleep(0.1)

    def close(self) -> None:
        """Remove every namespace this lab made (their veths go with them)."""
        for name in reversed(self._made):
            subprocess.run(["ip", "netns", "delete", name], capture_output=True)
        self._made.clear()

    def __enter__(self) -> NetLab:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()
