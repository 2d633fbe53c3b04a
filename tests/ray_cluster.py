"""A Ray cluster of several nodes on this machine for tests: ``ray start`` on loopback ports.

Each node is one ``ray start --block`` process in its own session; its processes (GCS, raylet, agents,
workers) are its descendants, recorded by pid and ended by pid when the node stops. Temporary and
session folders live in the folder given; usage statistics and the dashboard are off.
"""

from __future__ import annotations

import importlib.util
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pneumatic_gym.studies.local_ray import alive, descendants, end_processes

RAY_STEP = [
    pytest.mark.ray_cluster,
    pytest.mark.skipif(importlib.util.find_spec("ray") is None,
                       reason="the ray extra is not installed (pip install -e '.[ray]')"),
    pytest.mark.skipif(os.environ.get("PNEUMATIC_GYM_RAY_CLUSTER") != "1",
                       reason="starts Ray on this machine, too slow for the default run: set "
                       "PNEUMATIC_GYM_RAY_CLUSTER=1 (.ci/run does when Ray is installed)"),
]  # fmt: skip
"""The marks of a test that runs in .ci/run's Ray step only (``-m ray_cluster``), not in the default
run: a module's ``pytestmark``, or a test's decorators (`ray_step`)."""


def ray_step(test):  # type: ignore[no-untyped-def]
    """``test`` with the marks of `RAY_STEP`."""
    for mark in reversed(RAY_STEP):
        test = mark(test)
    return test

RAY_START = (
    "import sys; import ray._private.services as s; s.resolve_ip_for_localhost = lambda host: host; "
    "from ray.scripts.scripts import main; sys.argv[0] = 'ray'; main()"
)
"""``ray start`` that keeps ``--node-ip-address 127.0.0.1``: Ray 2.61's command replaces a loopback
address by the network interface's (``resolve_ip_for_localhost``), so the nodes would listen on it."""


def free_ports(n: int) -> list[int]:
    """``n`` distinct free TCP ports on 127.0.0.1."""
    socks, ports = [], []
    for _ in range(n):
        s = socket.socket()
        s.bind(("127.0.0.1", 0))
        socks.append(s)
        ports.append(s.getsockname()[1])
    for s in socks:
        s.close()
    return ports


def ray_env(tmp: Path, pythonpath: str) -> dict[str, str]:
    """The environment of every Ray process of a test (nodes and drivers)."""
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    env.update(RAY_TMPDIR=str(tmp), RAY_USAGE_STATS_ENABLED="0", RAY_AUTH_MODE="disabled",
               PYTHONPATH=pythonpath)  # fmt: skip
    return env


class Node:
    """One ``ray start --block`` node."""

    def __init__(self, args: list[str], env: dict[str, str], log: Path) -> None:
        self.log = open(log, "w")  # noqa: SIM115 - closed in stop()
        cmd = [sys.executable, "-c", RAY_START, "start", "--block", *args]
        self.proc = subprocess.Popen(cmd, env=env, stdout=self.log, stderr=subprocess.STDOUT,
                                     start_new_session=True)  # fmt: skip
        self.pids: set[int] = set()

    def record(self) -> None:
        """Remember the node's processes (called while it runs: workers come and go)."""
        self.pids |= set(descendants(self.proc.pid))

    def stop(self, hard: bool = False) -> None:
        """End the node and every process it started, by pid (``hard``: SIGKILL at once, a lost node)."""
        self.record()
        if self.proc.poll() is None:
            if hard:
                for pid in sorted(self.pids):
                    if alive(pid):
                        os.kill(pid, signal.SIGKILL)
            self.proc.send_signal(signal.SIGKILL if hard else signal.SIGTERM)
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        end_processes(sorted(self.pids | set(descendants(self.proc.pid))), timeout=15)
        self.log.close()

    def alive_pids(self) -> list[int]:
        """Recorded processes still running."""
        return [p for p in sorted(self.pids) if alive(p)]


class LocalCluster:
    """A head node and ``workers`` more, each with ``cpus`` CPUs, all on 127.0.0.1."""

    def __init__(self, tmp: Path, pythonpath: str, workers: int = 1, cpus: int = 1) -> None:
        self.tmp = tmp
        self.env = ray_env(tmp, pythonpath)
        self.nodes: list[Node] = []
        port, client = free_ports(2)
        self.address = f"127.0.0.1:{port}"
        try:
            self.nodes.append(Node(["--head", "--port", str(port), "--ray-client-server-port", str(client),
                                    "--include-dashboard", "false", "--disable-usage-stats",
                                    *self._common(cpus)], self.env, tmp / "head.log"))  # fmt: skip
            self._wait_for(1)
            for i in range(workers):
                self.nodes.append(Node(["--address", self.address, *self._common(cpus)], self.env,
                                       tmp / f"node{i + 1}.log"))  # fmt: skip
                self._wait_for(2 + i)
        except BaseException:
            self.stop()
            raise

    @staticmethod
    def _common(cpus: int) -> list[str]:
        nm, om, agent, agent_grpc, runtime, metrics, lo = free_ports(7)
        # the 51 worker ports must not hold one of the node's other ports (Ray refuses to start then)
        start = 20000 + lo % 20000
        while any(start <= q <= start + 50 for q in (nm, om, agent, agent_grpc, runtime, metrics)):
            start = 20000 + (start + 51 - 20000) % 20000
        return ["--node-ip-address", "127.0.0.1", "--num-cpus", str(cpus),
                "--node-manager-port", str(nm), "--object-manager-port", str(om),
                "--dashboard-agent-listen-port", str(agent), "--dashboard-agent-grpc-port", str(agent_grpc),
                "--runtime-env-agent-port", str(runtime), "--metrics-export-port", str(metrics),
                "--min-worker-port", str(start), "--max-worker-port", str(start + 50),
                "--object-store-memory", str(200 * 2**20)]  # fmt: skip

    def _wait_for(self, n: int, timeout: float = 90.0) -> None:
        """Until ``n`` nodes are alive (asked through ``ray status``-like python in a subprocess)."""
        # as pneumatic_gym.studies.local_ray.loopback: 127.0.0.1 kept as the loopback address
        code = ("import ray, ray._private.ray_constants as c; c.ENABLE_RAY_CLUSTER = False; "
                f"ray.init(address={self.address!r}, _node_ip_address='127.0.0.1', logging_level='error'); "
                "print(sum(1 for x in ray.nodes() if x['Alive']))")  # fmt: skip
        deadline = time.monotonic() + timeout
        while True:
            for node in self.nodes:
                if node.proc.poll() is not None:
                    raise RuntimeError(f"a ray node exited early (log in {node.log.name})")
            out = subprocess.run([sys.executable, "-c", code], env=self.env, capture_output=True, text=True,
                                 timeout=60)  # fmt: skip
            if out.returncode == 0 and out.stdout.strip().splitlines()[-1:] == [str(n)]:
                for node in self.nodes:
                    node.record()
                return
            if time.monotonic() > deadline:
                raise RuntimeError(f"the cluster did not reach {n} nodes: {out.stdout} {out.stderr[-2000:]}")
            time.sleep(0.5)

    def record(self) -> None:
        """Remember every node's current processes."""
        for node in self.nodes:
            node.record()

    def stop(self) -> None:
        """Stop the workers, then the head; every recorded process ended by pid."""
        for node in reversed(self.nodes):
            node.stop()

    def alive_pids(self) -> list[int]:
        """Processes of the cluster still running (empty after `stop`)."""
        return [p for node in self.nodes for p in node.alive_pids()]
