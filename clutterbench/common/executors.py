"""Where jobs run: in this process, in a local process pool that survives dying workers, or on a Ray
cluster. The generator's units and the evaluator's episodes are submitted the same way."""

from __future__ import annotations

import os
import sys


class SerialExecutor:
    def submit(self, fn, *args):
        return (fn, args)

    def result(self, handle):
        fn, args = handle
        return fn(*args)

    def shutdown(self):
        """Nothing to release: jobs run in this process (serial) or belong to the Ray cluster."""


class WorkerDied(RuntimeError):
    """The local pool's worker processes kept dying; the message says how to resume."""


class PoolExecutor:
    """A local process pool (the default for ``workers > 1``). A worker process that dies (killed, out
    of memory) breaks the whole pool; the pool is then started again and every job not yet finished
    is resubmitted, at most ``restarts`` times. Jobs must be safe to run twice (every unit and episode
    job is: deterministic, written atomically)."""

    def __init__(self, workers: int, restarts: int = 3):
        self.workers, self.restarts_left = workers, restarts
        self.pool = self._start()
        self.pending: list[list] = []  # [fn, args, future] of every job whose result was not read yet

    def _start(self):
        from concurrent.futures import ProcessPoolExecutor

        return ProcessPoolExecutor(self.workers)

    def submit(self, fn, *args):
        handle = [fn, args, self.pool.submit(fn, *args)]
        self.pending.append(handle)
        return handle

    def result(self, handle):
        from concurrent.futures.process import BrokenProcessPool

        while True:
            try:
                out = handle[2].result()
            except BrokenProcessPool:
                if self.restarts_left <= 0:
                    raise WorkerDied("worker processes died repeatedly (killed, or out of memory?); the finished work is "
                                       "kept: rerun the same command to resume, perhaps with fewer --workers") from None
                self._restart()
                continue
            self.pending.remove(handle)
            return out

    def _restart(self):
        print("clutterbench: a worker process died; restarting the pool and resubmitting the unfinished jobs",
              file=sys.stderr)
        self.restarts_left -= 1
        redo = [h for h in self.pending if not (h[2].done() and not h[2].cancelled() and h[2].exception() is None)]
        self.pool.shutdown(wait=False, cancel_futures=True)  # the jobs finished before the breakage keep their results
        self.pool = self._start()
        for h in redo:
            h[2] = self.pool.submit(h[0], *h[1])

    def shutdown(self):
        self.pool.shutdown(cancel_futures=True)


class RayExecutor:
    """Ray tasks (``--executor ray``): a running cluster if ``RAY_ADDRESS`` is set, else a local one.

    Workers return each unit's bytes to the driver, so no shared file system is needed.
    """

    def __init__(self, workers: int):
        try:
            import ray
        except ImportError:
            raise ValueError("executor 'ray' needs Ray: pip install 'clutterbench[ray]' (or pip install ray)") from None
        self.ray = ray
        if not ray.is_initialized():
            if os.environ.get("RAY_ADDRESS"):
                ray.init(address=os.environ["RAY_ADDRESS"], log_to_driver=False)
            else:
                ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        self._remotes: dict = {}

    def submit(self, fn, *args):
        if fn not in self._remotes:  # a module-level function (the generator's units, the evaluator's episodes)
            self._remotes[fn] = self.ray.remote(num_cpus=1)(fn)
        return self._remotes[fn].remote(*args)

    def result(self, handle):
        return self.ray.get(handle)

    def shutdown(self):
        """Nothing to release: jobs run in this process (serial) or belong to the Ray cluster."""


EXECUTORS = ("local", "ray")


def make_executor(name: str, workers: int):
    if name not in EXECUTORS:
        raise ValueError(f"unknown executor {name!r}; expected one of {', '.join(EXECUTORS)}")
    if not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    if name == "ray":
        return RayExecutor(workers)
    return PoolExecutor(workers) if workers > 1 else SerialExecutor()
