"""Hosts for tests: Linux network namespaces on one bridge, made and removed by the test.

``Hosts`` makes a namespace holding a bridge (the "switch", with the first address)
and one namespace per host, each joined to the switch by its own veth pair (its
"cable") with its own address. Everything lives inside namespaces the test made;
removing them removes their links too. Needs root and ``ip`` (iproute2).
"""

from __future__ import annotations

import os
import secrets
import shutil
import subprocess
from collections.abc import Sequence
from dataclasses import dataclass, field


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True)


def unavailable() -> str | None:
    """Why namespaces cannot be made here, or None."""
    if shutil.which("ip") is None:
        return "no 'ip' command (iproute2)"
    if os.geteuid() != 0:
        return "network namespaces need root"
    name = f"swprobe{secrets.token_hex(3)}"
    try:
        _ip("netns", "add", name)
    except subprocess.CalledProcessError as exc:
        return f"'ip netns add' is not allowed here: {exc.stderr.strip()}"
    _ip("netns", "del", name)
    return None


@dataclass
class Hosts:
    """Namespaces ``<tag>-sw`` (the switch) and ``<tag>-<host>`` on the subnet 10.<a>.<b>.0/24."""

    names: Sequence[str]
    tag: str = field(default_factory=lambda: "sw" + secrets.token_hex(2))
    made: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        octets = secrets.token_bytes(2)
        self.subnet = f"10.{200 + octets[0] % 50}.{octets[1]}"
        self.switch = f"{self.tag}-sw"
        self.address = {"switch": f"{self.subnet}.1"}
        self.cable: dict[str, str] = {}  # host -> its veth's end on the switch

    def __enter__(self) -> Hosts:
        try:
            self._netns(self.switch)
            _ip("-n", self.switch, "link", "add", "br0", "type", "bridge")
            _ip("-n", self.switch, "addr", "add", f"{self.address['switch']}/24", "dev", "br0")
            _ip("-n", self.switch, "link", "set", "br0", "up")
            for k, host in enumerate(self.names):
                ns, here, there = self.ns(host), f"{self.tag}h{k}", f"{self.tag}s{k}"
                self._netns(ns)
                _ip("link", "add", here, "netns", ns, "type", "veth", "peer", "name", there, "netns", self.switch)
                self.address[host] = f"{self.subnet}.{10 + k}"
                _ip("-n", ns, "addr", "add", f"{self.address[host]}/24", "dev", here)
                _ip("-n", ns, "link", "set", here, "up")
                _ip("-n", self.switch, "link", "set", there, "master", "br0")
                _ip("-n", self.switch, "link", "set", there, "up")
                self.cable[host] = there
        except BaseException:
            self.__exit__()
            raise
        return self

    def _netns(self, name: str) -> None:
        _ip("netns", "add", name)
        self.made.append(name)
        _ip("-n", name, "link", "set", "lo", "up")

    def ns(self, host: str) -> str:
        return self.switch if host == "switch" else f"{self.tag}-{host}"

    def run_in(self, host: str, args: Sequence[str]) -> list[str]:
        """``args`` as a command run on ``host``."""
        return ["ip", "netns", "exec", self.ns(host), *args]

    def cut(self, host: str, down: bool) -> None:
        """Unplug (or plug back) ``host``'s cable at the switch."""
        _ip("-n", self.switch, "link", "set", self.cable[host], "down" if down else "up")

    def __exit__(self, *exc: object) -> None:
        for name in reversed(self.made):
            subprocess.run(["ip", "netns", "del", name], capture_output=True)
        self.made.clear()
