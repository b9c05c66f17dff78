"""``serial``: this process, one job at a time."""

from __future__ import annotations

from harness.pipeline.backends.base import Backend, run_one
from harness.pipeline.runners import JobContext
from harness.pipeline.jobs import Job


class SerialBackend(Backend):
    """This process, one job at a time, in the plan's order."""

    slots = 1

    def __init__(self, ctx: JobContext):
        self.ctx = ctx
        self.outcomes: dict[int, object] = {}

    def submit(self, job: Job):
        handle = len(self.outcomes)
        self.outcomes[handle] = run_one(job, self.ctx)
        return handle

    def wait(self, handles):
        return [(h, self.outcomes.pop(h)) for h in handles]
