"""The thread rule and the concurrent flows: what the readings say beside a busy process, the count chosen from
them, and that neither the count nor running the two flows at once changes a single bit of a plan."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from dataclasses import replace

import pytest
import torch

from goalflow_core.compute.cpu_share import (
    Contention,
    CpuShareSample,
    CpuShareWindow,
    contention_of,
    read_cpu_share,
    threads_for,
)
from goalflow_core.compute.pair_runner import PairRunner
from goalflow_core.compute.thread_policy import ThreadPolicy
from goalflow_core.model.flow_cache import FlowCache
from goalflow_core.model.types import PlanResult
from tests.model.planner_fixtures import assert_same_plan, random_inputs, small_planner


def test_the_rule_gives_up_one_thread_per_core_that_other_work_takes() -> None:
    quiet = Contention(cpus=2, others_mean=0.0, steal_share=0.0, samples=10)
    assert threads_for(quiet, wanted=2) == 2
    assert threads_for(replace(quiet, others_mean=0.2), wanted=2) == 2  # now and then: not worth a thread
    assert threads_for(replace(quiet, others_mean=1.0), wanted=2) == 1  # one busy neighbour
    assert threads_for(replace(quiet, others_mean=5.0), wanted=2) == 1  # never below one
    assert threads_for(replace(quiet, steal_share=0.5), wanted=2) == 1  # the hypervisor takes a core's worth
    assert threads_for(Contention(16, 3.0, 0.0, 4), wanted=16) == 13
    assert threads_for(Contention(16, float("nan"), 0.0, 0), wanted=4) == 4  # run queue unknown: wanted


def test_contention_of_readings_averages_the_run_queue_and_takes_steal_from_the_counters() -> None:
    samples = [CpuShareSample(0.0, 2, 1, 100, 1000), CpuShareSample(0.1, 2, 0, 150, 1200),
               CpuShareSample(0.2, 2, None, 200, 1500)]
    contention = contention_of(samples)
    assert contention.others_mean == pytest.approx(0.5)  # the unread run queue is left out
    assert contention.steal_share == pytest.approx(100 / 500)
    assert contention.busy_cpus == pytest.approx(0.5 + 0.2 * 2)
    assert contention_of([]).samples == 0 and threads_for(contention_of([]), 2) == 2


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_a_busy_neighbour_process_shows_in_the_readings_and_the_policy_drops_a_thread() -> None:
    neighbour = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        time.sleep(0.3)
        readings = [read_cpu_share() for _ in range(5)]
        # the loop is always runnable; our own running threads (this one) are not counted
        assert all(r.others_running is not None and r.others_running >= 1 for r in readings), readings
        window = CpuShareWindow()
        for _ in range(5):
            window.sample()
        policy = ThreadPolicy(wanted=2, window=window)
        choice = policy.apply()
        assert choice.threads == 1 and choice.reduced and torch.get_num_threads() == 1
        assert "1 of 2 threads (cores shared" in choice.describe()
    finally:
        neighbour.kill()
        neighbour.wait()
        torch.set_num_threads(2)


def test_a_fixed_policy_sets_its_count_and_never_reads() -> None:
    policy = ThreadPolicy.fixed(1)
    choice = policy.apply()
    try:
        assert (choice.threads, choice.contention, policy.window.contention().samples >= 1) == (1, None, True)
        assert torch.get_num_threads() == 1 and choice.describe() == "1 thread"
    finally:
        torch.set_num_threads(2)


def test_pair_runner_runs_both_at_once_and_raises_after_both_end() -> None:
    runner = PairRunner()
    ended: list[str] = []
    both_running = threading.Barrier(2, timeout=10)  # only passes when the two run at the same time

    def task(name: str) -> str:
        both_running.wait()
        assert torch.get_num_threads() == 1
        ended.append(name)
        return name

    assert runner.run_pair(lambda: task("first"), lambda: task("second")) == ("first", "second")

    def slow_second() -> None:
        time.sleep(0.2)
        ended.append("slow second")

    def failing_first() -> None:
        raise ValueError("first failed")

    with pytest.raises(ValueError, match="first failed"):
        runner.run_pair(failing_first, slow_second)
    assert ended[-1] == "slow second"  # it had ended when the error came out
    runner.close()


@pytest.fixture(scope="module")
def planners():
    paired, plain = small_planner(), small_planner(concurrent_flows=False)
    assert paired.pair_runner is not None and plain.pair_runner is None
    encoding = paired.encode(random_inputs(paired.config, 1), token="0123456789abcdef")
    return paired, plain, encoding, paired.with_defaults(samples=32, steps=3)


def _on_new_thread(fn):
    out: list = []
    thread = threading.Thread(target=lambda: out.append(fn()))
    thread.start()
    thread.join()
    return out[0]


def test_adaptive_threads_concurrent_flows_and_the_progressive_stage_leave_the_final_plan_bit_identical(
    planners,
) -> None:
    paired, plain, encoding, params = planners

    def plain_plan() -> PlanResult:
        torch.set_num_threads(2)
        return plain.plan(encoding, params)

    reference = _on_new_thread(plain_plan)
    neighbour = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        time.sleep(0.3)

        def adapted(progressive: bool) -> tuple[int, PlanResult]:
            policy = ThreadPolicy(wanted=2)
            for _ in range(3):
                policy.observe()
            threads = policy.apply().threads
            if progressive:
                *_, final = paired.plan_progressive(encoding, params, FlowCache(), provisional_samples=8)
                return threads, final
            return threads, paired.plan(encoding, params)

        for progressive in (False, True):
            threads, result = _on_new_thread(lambda p=progressive: adapted(p))
            assert threads == 1  # the neighbour took a core
            assert_same_plan(result, reference)
    finally:
        neighbour.kill()
        neighbour.wait()
    for threads in (1, 2):  # and on a quiet or a pinned machine, each count by hand
        def fixed(n: int = threads) -> PlanResult:
            torch.set_num_threads(n)
            return paired.plan(encoding, params)

        assert_same_plan(_on_new_thread(fixed), reference)
    cache = FlowCache()
    first = paired.plan(encoding, params, cache)  # both flows stored by the pair, then reused
    again = paired.plan(encoding, params, cache)
    assert_same_plan(first, reference)
    assert_same_plan(again, reference)
    assert set(again.reused_flows) == {"flow", "shadow_flow"}
