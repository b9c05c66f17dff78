"""The env workers' message protocol (harness/core/workers.py): a share of envs stepped in the
calling process answers like a worker process, errors included, and a pool closes it."""

import multiprocessing

import pytest

from harness.core import workers


def _setup():
    return {"n": 0, "closed": False}, "ready"


def _handle(state, command, payload):
    if command == "add":
        state["n"] += payload
        return state["n"]
    raise ValueError(f"unknown command {command!r}")


def _teardown(state):
    state["closed"] = True


def _serve(conn):
    workers.serve(conn, _setup, _handle, _teardown)


def test_a_local_share_answers_like_a_worker_process():
    parent, child = multiprocessing.get_context("fork").Pipe()
    proc = multiprocessing.get_context("fork").Process(target=_serve, args=(child,), daemon=True)
    proc.start()
    child.close()
    local = workers.LocalShare(_setup, _handle, _teardown)
    conns = [local, parent]
    assert workers.gather(conns, lambda: None) == ["ready", "ready"]
    for conn in conns:
        conn.send(("add", 2))
    for conn in conns:
        conn.send(("add", 3))
    assert workers.gather(conns, lambda: None) == [2, 2]  # answers come in the order asked
    assert workers.gather(conns, lambda: None) == [5, 5]
    for conn in conns:
        conn.send(("bad", None))
    closed = []
    with pytest.raises(RuntimeError, match="unknown command 'bad'"):
        workers.gather(conns, lambda: closed.append(True))
    assert closed == [True]
    state = local._state
    workers.stop(conns, [proc])
    assert state["closed"] and local.closed and not proc.is_alive()
    with pytest.raises(EOFError):
        local.recv()


def test_polling_gives_up_and_blocks_when_no_answer_comes():
    parent, child = multiprocessing.Pipe()
    workers._await(parent, 0.01)  # returns after the spin although nothing came
    child.send(("ok", 1))
    workers._await(parent, 10.0)  # returns at once: data is there
    assert parent.recv() == ("ok", 1)


def test_children_fork_from_a_server_that_imported_the_harness(tmp_path):
    """child_context's children start with the harness, torch and SB3 already imported (a fresh
    interpreter per child paid seconds of imports), and with the modules a caller asked for."""
    import subprocess
    import sys

    (tmp_path / "probe.py").write_text(
        "import sys\n\n"
        "def loaded(queue):\n"
        "    queue.put(sorted(m for m in ('torch', 'stable_baselines3', 'harness.sb3.batched',\n"
        "                                 'harness.pipeline.sandbox', 'harness.scenarios.metaworld')\n"
        "                     if m in sys.modules))\n"
    )
    script = (
        "import sys\n"
        f"sys.path.insert(0, {str(tmp_path)!r})\n"
        "import probe\n"
        "from harness.core.workers import child_context\n"
        "ctx = child_context('harness.scenarios.metaworld')\n"
        "queue = ctx.Queue()\n"
        "proc = ctx.Process(target=probe.loaded, args=(queue,))\n"
        "proc.start()\n"
        "print(ctx.get_start_method(), *queue.get())\n"
        "proc.join()\n"
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300, check=True)
    assert out.stdout.split() == [
        "forkserver",
        "harness.pipeline.sandbox",
        "harness.sb3.batched",
        "harness.scenarios.metaworld",
        "stable_baselines3",
        "torch",
    ]
