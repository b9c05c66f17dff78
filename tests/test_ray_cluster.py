"""The Ray executor on a real two-node cluster whose nodes share no file system: a head (no CPUs, so
every job runs on the other node) and a second node started with ``ray start --address`` in its own
mount namespace, where a tmpfs hides the head's cache and results folders."""

import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from harness.pipeline.store import ArtifactStore
from tests.test_executors import bench_cli, bench_process, returns

pytest.importorskip("ray", reason="the Ray executor is the optional extra .[ray] (CI installs it)")
pytestmark = pytest.mark.skipif(
    os.geteuid() != 0 or shutil.which("unshare") is None, reason="a private mount namespace needs root and unshare"
)

RAY = str(Path(sys.executable).with_name("ray"))
GRID = ("--defense", "ppo", "--attacks", "random,sa-rl", "--suite", "smoke", "--budget", "smoke",
        "--episodes", "4", "--no-progress")  # fmt: skip


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class TwoNodes:
    """``ray start --head`` with no CPUs, and a second node of 2 CPUs that cannot see ``hidden``."""

    def __init__(self, hidden: Path, node_cache: Path):
        self.hidden, self.node_cache = hidden, node_cache
        self.temp = Path(tempfile.mkdtemp(prefix="rt", dir="/tmp"))  # short: Ray's socket paths
        self.address = f"127.0.0.1:{_free_port()}"
        self.env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
        common = [f"--temp-dir={self.temp}", "--disable-usage-stats"]
        subprocess.run(
            [RAY, "start", "--head", f"--port={self.address.split(':')[1]}", "--num-cpus=0",
             "--include-dashboard=false", *common],
            check=True, capture_output=True, env=self.env, timeout=180,
        )  # fmt: skip
        self.common = common
        self.node = None
        self.start_node()

    def start_node(self) -> None:
        script = f'mount -t tmpfs tmpfs "{self.hidden}" && exec "{RAY}" start --address={self.address} --num-cpus=2 --block {" ".join(self.common)}'
        self.node = subprocess.Popen(
            ["unshare", "--mount", "--propagation", "private", "--", "sh", "-c", script],
            env={**self.env, "BENCH_NODE_CACHE": str(self.node_cache)},
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
        )
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline:
            status = subprocess.run(
                [RAY, "status", f"--address={self.address}"], capture_output=True, text=True, env=self.env
            )
            if "2.0 CPU" in status.stdout:
                return
            time.sleep(2)
        raise RuntimeError(f"the second Ray node did not join: {status.stdout[-500:]} {status.stderr[-500:]}")

    def kill_node(self) -> None:
        os.killpg(self.node.pid, signal.SIGKILL)  # the node's raylet and workers with it
        self.node.wait()
        subprocess.run(["pkill", "-9", "-f", f"{self.node_cache}|bench-node"], check=False)

    def stop(self) -> None:
        if self.node is not None and self.node.poll() is None:
            os.killpg(self.node.pid, signal.SIGKILL)
        subprocess.run(["pkill", "-9", "-f", str(self.temp)], check=False)  # this cluster's processes only
        shutil.rmtree(self.temp, ignore_errors=True)


@pytest.fixture
def cluster(tmp_path):
    hidden = tmp_path / "head"
    hidden.mkdir()
    nodes = TwoNodes(hidden, tmp_path / "node-cache")
    yield nodes
    nodes.stop()


@pytest.mark.timeout(1200)
def test_a_grid_on_nodes_without_the_heads_files(cluster, tmp_path):
    """Artifacts travel to the node and back through the object store: the same records as serial,
    every artifact in the head's cache and intact, and nothing retrained on a second run."""
    serial = tmp_path / "serial"
    proc = bench_cli("run", *GRID, "--cache", str(serial / "cache"), "--results", str(serial / "results"), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr

    head = ("--executor", "ray", "--ray-address", cluster.address, "--cache", str(cluster.hidden / "cache"),
            "--results", str(cluster.hidden / "results"))  # fmt: skip
    proc = bench_cli("run", *GRID, *head, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    (shipped,) = [line for line in proc.stderr.splitlines() if "job(s) ran on nodes without the head's files" in line]
    print(shipped)  # the overhead docs/cluster.md quotes (pytest -s)
    assert returns(cluster.hidden / "results") == returns(serial / "results")

    built = sorted(p.name for p in (serial / "cache").glob("??/*") if (p / "manifest.json").exists())
    store = ArtifactStore(cluster.hidden / "cache")
    assert built and sorted(p.name for p in store.root.glob("??/*")) == built
    assert all(store.has(key, repair=False) for key in built)
    on_node = [p.name for p in cluster.node_cache.glob("*/cache/??/*")]
    assert set(on_node) == set(built)  # trained there, shipped back

    again = bench_cli("run", *GRID, *head, cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    assert "done in" not in again.stderr and "job(s) ran on nodes" not in again.stderr  # all reused on the head


@pytest.mark.timeout(1200)
def test_a_node_killed_mid_job_fails_its_job_alone_and_the_run_resumes(cluster, tmp_path):
    head = ("--executor", "ray", "--ray-address", cluster.address, "--cache", str(cluster.hidden / "cache"),
            "--results", str(cluster.hidden / "results"))  # fmt: skip
    quick = [*GRID[:-1], "--no-progress"]
    quick[quick.index("--budget") + 1] = "quick"  # a victim that trains for a while
    proc = bench_process("run", *quick, *head, cwd=tmp_path)
    deadline = time.monotonic() + 600
    while not list(cluster.node_cache.glob("*/cache/??/.tmp-*")) and time.monotonic() < deadline:
        time.sleep(1)  # the victim's training has started on the node
    cluster.kill_node()
    out, err = proc.communicate(timeout=600)
    assert proc.returncode == 1, err
    assert "job(s) failed" in err and "re-run to resume" in err
    assert "train ppo victim" in err.split("job(s) failed", 1)[1]

    cluster.start_node()
    proc = bench_cli("run", *quick, *head, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert len(returns(cluster.hidden / "results")) == 3 * 4  # clean, random, sa-rl × 4 episodes
