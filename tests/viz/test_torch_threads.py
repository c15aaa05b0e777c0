"""single_threaded_torch: main-thread torch work leaves no OpenMP team behind (goalflow_viz/interactive/threads.py)."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest
import torch

SCRIPT = textwrap.dedent("""
    import os
    import torch
    from goalflow_viz.interactive.threads import single_threaded_torch

    def threads():
        return len(os.listdir("/proc/self/task"))

    def parallel_op():
        x = torch.ones(4_000_000)
        return float((x * 2.0).sum())  # far above torch's grain size: runs on the OpenMP team when there is one

    wanted = torch.get_num_threads()
    before = threads()
    with single_threaded_torch():
        assert torch.get_num_threads() == 1
        parallel_op()
    inside = threads()
    assert torch.get_num_threads() == wanted
    parallel_op()
    print(before, inside, threads(), wanted)
""")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="counts threads through /proc")
def test_single_threaded_block_creates_no_openmp_team_and_restores_the_count() -> None:
    # a fresh interpreter: this test process's main thread may already own a team from earlier tests
    done = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    before, inside, after, wanted = (int(v) for v in done.stdout.split())
    assert inside == before  # no helper threads for the block's parallel ops
    if wanted > 1 and torch.get_num_threads() > 1:
        assert after > inside  # the same op outside the block does start a team: the count was restored
