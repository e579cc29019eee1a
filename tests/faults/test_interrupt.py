"""Ctrl-C reaches every process of the terminal's process group: the batch's parent stops it
with one line and exit code 130, the worker processes print no traceback of their own, and
nothing half-written is left under a final name."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

from tests.conftest import REPO

#: Ctrl-C as a terminal's Python takes it: a KeyboardInterrupt. A test run started in the
#: background by a shell without job control (``pytest &`` in a script) has SIGINT ignored, its
#: children inherit that, and Python keeps ignoring a signal it starts with ignored.
AS_IN_A_TERMINAL = "import signal; signal.signal(signal.SIGINT, signal.default_int_handler)\n"
#: A batch of slow units on two worker processes; "running" once the first unit is done.
SCRIPT = AS_IN_A_TERMINAL + """
import sys, time
from kgdata.batch.executors import LocalExecutor
from kgdata.batch.runner import run_batch
from tests.faults.test_interrupt import slow_unit

results = run_batch(slow_unit, [(str(i), i) for i in range(40)], LocalExecutor(2),
                    on_result=lambda r: print("running", flush=True))
"""


def slow_unit(index: int):
    from kgdata.batch.units import UnitResult

    time.sleep(0.3)
    return UnitResult(str(index), "done")


def test_ctrl_c_stops_a_batch_without_a_traceback_from_the_workers():
    process = subprocess.Popen([sys.executable, "-c", SCRIPT], cwd=REPO, text=True,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               start_new_session=True)  # its own group, as a terminal's
    assert process.stdout.readline().strip() == "running"
    os.killpg(process.pid, signal.SIGINT)  # what Ctrl-C sends: every process of the group
    _, errors = process.communicate(timeout=60)
    # the parent's own KeyboardInterrupt (a bare script has no CLI to turn it into one line)
    assert errors.count("Traceback") == 1 and errors.rstrip().endswith("KeyboardInterrupt")
    assert "ForkServerProcess" not in errors  # how a worker process heads its own traceback


def test_the_cli_turns_ctrl_c_into_exit_code_130(tmp_path):
    cli = AS_IN_A_TERMINAL + "import runpy; runpy.run_module('kgdata', run_name='__main__')"
    process = subprocess.Popen(
        [sys.executable, "-c", cli, "normalize", str(REPO / "samples" / "meshes"), "--out",
         str(tmp_path / "models"), "--workers", "2"], cwd=REPO, text=True,
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)
    deadline = time.monotonic() + 120
    while not any((tmp_path / "models").rglob("meta.json")) and time.monotonic() < deadline:
        time.sleep(0.2)  # a first instance written: the batch is running
    os.killpg(process.pid, signal.SIGINT)
    output, _ = process.communicate(timeout=120)
    assert process.returncode == 130 and "Traceback" not in output
    assert not [p for p in (tmp_path / "models").rglob("*") if ".tmp" in p.name]
