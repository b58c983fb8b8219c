"""Run benchmark tasks in worker processes (or in this one), shared by make_scenes.py and grasp_check.py."""
from __future__ import annotations

import multiprocessing as mp
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait


def run_tasks(fn, tasks, *, workers: int = 1, budget_s: float | None = None, log=print):
    """Yield (index, fn(task)) for each task, in completion order.

    `fn` must be a module-level function (workers are spawned: CUDA and Warp do not survive a fork).
    Worker processes are reused from task to task, so a worker may keep state (e.g. a built simulator)
    between them. With `budget_s`, no task starts after that many seconds, except the first `workers`
    ones, which start together (spawning a worker takes a while on a loaded machine: that must not
    decide how many start); the ones running finish. At most `workers` tasks are in flight, so the
    budget also holds with several workers.
    """
    tasks = list(tasks)
    t0 = time.perf_counter()

    def spent(i):
        return i >= max(1, workers) and budget_s is not None and time.perf_counter() - t0 > budget_s

    def stop_note(i):
        log(f"budget of {budget_s} s spent; not starting the last {len(tasks) - i} of {len(tasks)} tasks")

    if workers <= 1:
        for i, task in enumerate(tasks):
            if spent(i):
                stop_note(i)
                return
            yield i, fn(task)
        return
    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
        running, nxt = {}, 0
        while nxt < len(tasks) or running:
            while nxt < len(tasks) and len(running) < workers:
                if spent(nxt):
                    stop_note(nxt)
                    nxt = len(tasks)
                    break
                running[pool.submit(fn, tasks[nxt])] = nxt
                nxt += 1
            if not running:
                break
            done, _ = wait(running, return_when=FIRST_COMPLETED)
            for fut in done:
                yield running.pop(fut), fut.result()
