"""Worker processes get a bounded share of the cores (harness.sim.cpu_share)."""

import multiprocessing as mp
import os

from harness.sim import cpu_share


def _pools() -> dict:
    import torch

    return {"torch": torch.get_num_threads(), **{k: os.environ.get(k) for k in cpu_share.THREAD_VARS}}


def test_shares_divide_the_cores_and_never_reach_zero():
    assert cpu_share.threads_per_process(1, cores=8) == 8
    assert cpu_share.threads_per_process(3, cores=8) == 2
    assert cpu_share.threads_per_process(16, cores=8) == 1
    assert cpu_share.thread_env(1)["LP_NUM_THREADS"] == "0"  # llvmpipe draws in the calling thread
    assert cpu_share.thread_env(4)["OMP_NUM_THREADS"] == "4"
    # the workers yield to the policy's process only where the processes outnumber the cores
    assert cpu_share.worker_niceness(1, cores=2) == 0 and cpu_share.worker_niceness(15, cores=16) == 0
    assert cpu_share.worker_niceness(2, cores=2) == cpu_share.worker_niceness(16, cores=16) == cpu_share.WORKER_NICENESS


def test_spawned_children_start_with_the_share_and_the_parent_keeps_its_own(monkeypatch):
    monkeypatch.setenv("OMP_NUM_THREADS", "7")
    monkeypatch.delenv("LP_NUM_THREADS", raising=False)
    with cpu_share.children_threads(1):
        pool = mp.get_context("spawn").Pool(1)
    with pool:
        child = pool.apply(_pools)
    assert child["torch"] == 1 and child["OMP_NUM_THREADS"] == "1" and child["LP_NUM_THREADS"] == "0"
    assert os.environ["OMP_NUM_THREADS"] == "7" and "LP_NUM_THREADS" not in os.environ
