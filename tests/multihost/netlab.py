"""Hosts on one machine: network namespaces joined by a switch of their own (`make multihost-test`).

Lab ``n`` (several may exist at once) is hosts that are Linux network namespaces ``pfm<n>-<host>``,
each with one interface, ``eth0``, the end of a veth pair whose other end is a port of a bridge in
the switch's namespace ``pfm<n>-switch``; the test process reaches the hosts through one more port
of the switch, the veth ``pfm<n>-root`` in this machine's namespace. The addresses are the lab's
own (``10.251.<77+n>.0/24``): no server listens on this machine's own interfaces, and nothing of the
machine's network is touched but that one link.

A **partition** takes a host's switch port down (:meth:`NetLab.cut`): its packets go nowhere,
silently, as when a cable or a switch fails (no reset reaches either side); :meth:`NetLab.heal`
brings it back. The kernel here has no ``netem`` qdisc, so slow and lossy links are a userspace
proxy instead (``tests/multihost/lossy_proxy.py``).

Needs root and iproute2 (``ip netns``); :func:`unavailable` says why not where it cannot run.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

PREFIX = "pfm"
#: Lab n's /24 is 10.251.(77 + n): hosts get .1, .2, ... in the order given, this machine's end .254.
SUBNETS = "10.251.{}"
FIRST_SUBNET = 77


def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check)


def unavailable() -> str | None:
    """Why namespaces cannot be made here, or None where they can."""
    if shutil.which("ip") is None:
        return "iproute2's `ip` is not installed (apt-get install iproute2)"
    if os.geteuid() != 0:
        return "network namespaces need root (run `make multihost-test` as root)"
    probe = f"{PREFIX}-probe"
    made = ip("netns", "add", probe, check=False)
    if made.returncode != 0:
        return f"`ip netns add` failed: {made.stderr.strip()}"
    ip("netns", "del", probe, check=False)
    taken = ip("-4", "addr", check=False).stdout
    for n in range(4):
        subnet = SUBNETS.format(FIRST_SUBNET + n)
        if f" {subnet}." in taken and f"{PREFIX}{n}-root" not in taken:
            return f"this machine already uses {subnet}.0/24; the lab needs it for itself"
    return None


class NetLab:
    """Lab ``index``'s namespaces and links (0-3). ``hosts``: short names (at most 9 characters)."""

    def __init__(self, hosts: list[str], index: int = 0):
        self.hosts = list(hosts)
        self.prefix = f"{PREFIX}{index}-"
        self.switch, self.root_link = f"{self.prefix}switch", f"{self.prefix}root"
        subnet = SUBNETS.format(FIRST_SUBNET + index)
        self.addresses = {host: f"{subnet}.{i + 1}" for i, host in enumerate(self.hosts)}
        self.root_address = f"{subnet}.254"

    def namespace(self, host: str) -> str:
        return f"{self.prefix}{host}"

    @staticmethod
    def port(host: str) -> str:
        """The host's port on the switch (in the switch's namespace)."""
        return f"p-{host}"

    def up(self) -> "NetLab":
        self.down()  # what an earlier run left behind, if it was killed
        ip("netns", "add", self.switch)
        ip("-n", self.switch, "link", "add", "br0", "type", "bridge")
        ip("-n", self.switch, "link", "set", "br0", "up")
        for host in self.hosts:
            ns = self.namespace(host)
            ip("netns", "add", ns)
            ip("-n", ns, "link", "set", "lo", "up")
            ip("-n", ns, "link", "add", "eth0", "type", "veth", "peer", "name", self.port(host), "netns", self.switch)
            ip("-n", ns, "addr", "add", f"{self.addresses[host]}/24", "dev", "eth0")
            ip("-n", ns, "link", "set", "eth0", "up")
            self._plug(self.port(host))
        ip("link", "add", self.root_link, "type", "veth", "peer", "name", "p-root", "netns", self.switch)
        ip("addr", "add", f"{self.root_address}/24", "dev", self.root_link)
        ip("link", "set", self.root_link, "up")
        self._plug("p-root")
        return self

    def _plug(self, port: str) -> None:
        ip("-n", self.switch, "link", "set", port, "master", "br0")
        ip("-n", self.switch, "link", "set", port, "up")

    def down(self) -> None:
        """Delete the lab: its namespaces (their veth ends go with them) and this machine's link."""
        listed = ip("netns", "list", check=False).stdout.split()
        for name in listed:
            if name.startswith(self.prefix):
                ip("netns", "del", name, check=False)
        ip("link", "del", self.root_link, check=False)

    def cut(self, host: str) -> None:
        """Partition ``host`` from every other host (and from the test)."""
        ip("-n", self.switch, "link", "set", self.port(host), "down")

    def heal(self, host: str) -> None:
        ip("-n", self.switch, "link", "set", self.port(host), "up")

    def command(self, host: str, argv: list[str]) -> list[str]:
        """``argv`` run on ``host`` (``ip netns exec`` execs it: the pid is the command's own)."""
        return ["ip", "netns", "exec", self.namespace(host), *argv]

    def spawn(self, host: str, argv: list[str], log: Path, env: dict[str, str]) -> subprocess.Popen:
        """Start ``argv`` on ``host``, its stdout and stderr into ``log``."""
        with open(log, "ab") as out:
            return subprocess.Popen(self.command(host, argv), stdout=out, stderr=subprocess.STDOUT, env=env)
