"""Process pools started from a process that a fork server started (as ``make bench`` runs each
case): their workers are this process's own children and do their work."""

from __future__ import annotations

import multiprocessing as mp
import os
from concurrent.futures import ProcessPoolExecutor

import pytest
from assured_marl.workers import worker_pool

pytestmark = pytest.mark.guard


def _parent_pid(_task: int) -> int:
    return os.getppid()


def _pool_from_here() -> tuple[int, list[int]]:
    with worker_pool(2) as ex:
        return os.getpid(), list(ex.map(_parent_pid, range(4)))


def test_a_pool_inside_a_fork_server_child_runs_its_work_in_its_own_children():
    with ProcessPoolExecutor(max_workers=1, mp_context=mp.get_context("forkserver")) as outer:
        me, parents = outer.submit(_pool_from_here).result(timeout=120)
    assert parents == [me] * 4
