"""``wisar_common.processes``: the stages' worker processes are forks of one fork server that imported their
modules, not spawned interpreters that import them again. Each case runs in a new interpreter (a process has
one fork server)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

pytestmark = pytest.mark.skipif(sys.platform != "linux", reason="the fork server is Linux's start method here")

PROBE = """
import json, os, signal, sys
from concurrent.futures import ProcessPoolExecutor
from wisar_common.processes import start_worker_server, worker_context
from tests.helpers.env import worker_state

START = {start}
if START:
    start_worker_server(["wisar.simulation.driver"])
ctx = worker_context(["stimuli.synthetic.flyover"])
with ProcessPoolExecutor(2, mp_context=ctx) as pool:
    states = list(pool.map(worker_state, [["wisar.simulation.driver", "stimuli.synthetic.flyover", "pandas"]] * 2))
print(json.dumps({{"method": ctx.get_start_method(), "me": os.getpid(), "states": states,
                   "caller_sigint": signal.getsignal(signal.SIGINT) is signal.default_int_handler}}))
"""


def _probe(start: bool) -> dict:
    res = subprocess.run([sys.executable, "-c", PROBE.format(start=start)], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout)


def test_a_demo_s_fork_server_imports_every_stage_once_and_its_workers_ignore_ctrl_c():
    out = _probe(True)
    assert out["method"] == "forkserver" and out["caller_sigint"]  # the caller's Ctrl-C is its own again
    for s in out["states"]:
        # the server's modules (the first list: the demo's), and what they import, are there before any job;
        # a later stage's list does not change a running server, so its workers do not have the renderer
        assert s["imported"] == ["wisar.simulation.driver", "pandas"]
        assert s["sigint_ignored"] and s["ppid"] != out["me"]  # a fork of the server, not of the caller


def test_without_an_early_start_the_first_stage_s_modules_are_the_servers_and_ctrl_c_is_the_workers():
    out = _probe(False)
    assert out["method"] == "forkserver"
    for s in out["states"]:
        assert s["imported"][0] == "stimuli.synthetic.flyover" and "wisar.simulation.driver" not in s["imported"]
        assert not s["sigint_ignored"] and s["ppid"] != out["me"]
