"""The recording process is started from the entry point only for a run that records,
and one never taken does not outlive the command."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest
from flexlink.orchestrator.rerun_process import rerun_wanted


@pytest.mark.parametrize(("argv", "wanted"), [
    (["cosim", "run"], True),
    (["cosim", "run", "--stop", "1"], True),
    (["cosim", "run", "--rerun", "save"], True),
    (["cosim", "run", "--rerun=spawn"], True),
    (["cosim", "run", "--rerun", "connect=rerun+http://127.0.0.1:9/proxy"], True),
    (["cosim", "run", "--rerun", "off"], False),
    (["cosim", "run", "--rerun=off", "--stop", "1"], False),
    (["cosim", "run", "--rerun", "bogus"], False),
    (["cosim", "run", "--help"], False),
    (["sweep", "run"], False),
    (["paper"], False),
    ([], False),
])
def test_only_a_cosim_run_that_records_wants_the_process(argv, wanted):
    assert rerun_wanted(argv) is wanted


def test_a_process_never_taken_is_stopped_when_the_command_exits():
    script = textwrap.dedent("""
        from flexlink.orchestrator import rerun_process
        rerun_process.prestart()
        print(rerun_process._PRESTARTED[0].pid, flush=True)
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr
    pid = int(proc.stdout)
    with pytest.raises(ProcessLookupError):  # killed and reaped by the command itself
        os.kill(pid, 0)
