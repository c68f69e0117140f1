"""Demo workers kept to the tasks whose envs they built (harness.data.workers)."""

import os

import numpy as np
import pytest

from harness.data.workers import run_jobs
from harness.errors import ThawError
from harness.sim.affinity import TaskAffinity

COST = {"can-to-bin": 360, "stack": 240, "lift": 120}  # tabletop-mini's step limits


def _simulate(jobs, workers, duration):
    """Each worker takes its next job when it is free; -> the tasks each worker ran, in order."""
    plan, clock, ran = TaskAffinity(jobs, lambda job: job[0], COST), [0.0] * workers, [[] for _ in range(workers)]
    free = list(range(workers))
    while free:
        w = min(free, key=lambda k: (clock[k], k))
        job = plan.next(w)
        if job is None:
            free.remove(w)
            continue
        ran[w].append(job[0])
        clock[w] += duration[job[0]]
    return ran, max(clock)


def _builds(tasks_run):
    return sum(len(set(tasks)) for tasks in tasks_run)


def test_two_workers_build_four_envs_for_three_tasks_and_end_together():
    jobs = [(t, i) for t in COST for i in range(6)]
    ran, end = _simulate(jobs, 2, COST)
    assert sorted(sum(ran, [])) == sorted(t for t, _ in jobs)
    # one task each to start (the longest two), the shortest one last: at most four builds, not
    # the six a shared queue makes, and the run ends within one short job of the ideal
    assert [r[0] for r in ran] == ["can-to-bin", "stack"] and _builds(ran) <= 4
    assert end - sum(6 * c for c in COST.values()) / 2 <= COST["lift"]
    # the same with the demos' lengths off their step limits (retries, early successes)
    ran, end = _simulate(jobs, 2, {"can-to-bin": 300, "stack": 290, "lift": 100})
    assert _builds(ran) <= 4 and end - (6 * 690) / 2 <= 100
    for tasks in ran:  # a worker never returns to a task it left: it keeps one env
        switches = [a for a, b in zip(tasks, tasks[1:], strict=False) if a != b]
        assert len(switches) == len(set(switches))


def test_more_workers_than_tasks_share_the_longest_and_fewer_jobs_than_workers_idle_the_rest():
    ran, _ = _simulate([(t, i) for t in COST for i in range(4)], 4, COST)
    assert [r[0] for r in ran] == ["can-to-bin", "stack", "lift", "can-to-bin"]
    ran, _ = _simulate([("lift", 0)], 3, COST)
    assert ran == [["lift"], [], []]


def _record(job):
    return job[0], job[1], os.getpid()


def _fail_on_second(job):
    if job[1] == 1:
        raise ValueError(f"no demo for {job[0]} {job[1]}")
    return job


def _die_on_second(job):
    if job[1] == 1:
        os._exit(3)
    return job


def test_every_job_runs_once_on_real_processes_each_keeping_to_its_tasks():
    jobs = [(t, i) for t in COST for i in range(3)]
    results = list(run_jobs(jobs, 2, _record, task_of=lambda job: job[0], cost=COST))
    assert sorted((t, i) for t, i, _ in results) == sorted(jobs)
    pids = {pid for *_, pid in results}
    assert len(pids) == 2 and os.getpid() not in pids
    # in each process the jobs come task by task: it never goes back to a task whose env it closed
    for pid in pids:
        tasks = [t for t, _, p in results if p == pid]
        left = [a for a, b in zip(tasks, tasks[1:], strict=False) if a != b]
        assert len(left) == len(set(left)) and not set(left) & {tasks[-1]}


def test_a_failed_or_dead_worker_is_reported_in_one_line():
    jobs = [("lift", i) for i in range(3)]
    with pytest.raises(ThawError, match=r"^data worker \d failed: ValueError: no demo for lift 1$"):
        list(run_jobs(jobs, 2, _fail_on_second, task_of=lambda job: job[0], cost=COST))
    with pytest.raises(ThawError, match=r"^data worker \d died \(exit code 3\) running a job of lift$"):
        list(run_jobs(jobs, 2, _die_on_second, task_of=lambda job: job[0], cost=COST))


@pytest.mark.slow  # 20-30 s: six demos collected twice
def test_two_workers_make_the_same_dataset_as_one(tmp_path):
    from harness.data.generate import GenerateSpec, generate
    from harness.data.lerobot_read import LeRobotDataset

    spec = GenerateSpec(tasks=("lift", "stack"), episodes_per_task=2, seed=3, camera_size=32)
    generate(tmp_path / "one", spec, workers=1, progress=False)
    generate(tmp_path / "two", spec, workers=2, progress=False)
    a, b = LeRobotDataset(tmp_path / "one"), LeRobotDataset(tmp_path / "two")
    assert len(a) == len(b) == 4 and a.tasks == b.tasks
    for i in range(len(a)):
        np.testing.assert_array_equal(a.episodes[i].action, b.episodes[i].action)
        np.testing.assert_array_equal(a.episodes[i].state, b.episodes[i].state)
        for key in a.cameras.values():
            np.testing.assert_array_equal(a.frames(i, key), b.frames(i, key))
