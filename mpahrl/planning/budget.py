"""The planner's budget: work counted in Drake collision queries, with wall-clock time as a
safety net only.

A search that ends when it has spent a number of queries ends at the same point on an idle and
on a loaded machine, so a seeded plan is the same plan everywhere (a clock-ended search is cut
wherever the machine's load puts the clock). A 2-D prefilter decision (the clearance field or
a blocked-base cell) costs about a quarter of a Drake query (a Python loop over the robot's
discs) and counts as that, so a search that only ever meets provably free states still ends.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

PREFILTER_COST = 0.25
"""Work of one prefilter decision in Drake queries. A least-squares fit of plan time over the
201 plans of ``bench/planning.py --layouts 0 8 9 --live tidy_house:8`` (two planners) gave
0.25 ms per Drake query of the search (OMPL's work around it included) and 0.055 ms per
prefilter decision."""


class WorkCounter:
    """Validity checks spent by one plan: Drake queries and prefilter decisions."""

    def __init__(self) -> None:
        self.drake = 0
        self.prefilter = 0

    @property
    def work(self) -> float:
        return self.drake + PREFILTER_COST * self.prefilter


@dataclass(frozen=True)
class Budget:
    """Work up to ``limit`` (in Drake queries, of ``counter``) and time up to ``deadline``
    (``time.perf_counter()``); a search stops at whichever comes first."""

    counter: WorkCounter
    limit: float
    deadline: float

    @classmethod
    def start(cls, checks: float, seconds: float) -> "Budget":
        return cls(WorkCounter(), float(checks), time.perf_counter() + seconds)

    def out_of_time(self) -> bool:
        return time.perf_counter() > self.deadline

    def exhausted(self) -> bool:
        return self.counter.work >= self.limit or time.perf_counter() > self.deadline

    def remaining(self) -> float:
        return max(self.limit - self.counter.work, 0.0)

    def share(self, fraction: float) -> "Budget":
        """A budget for a part of the plan: ``fraction`` of the work left, the same deadline."""
        return Budget(self.counter, self.counter.work + fraction * self.remaining(), self.deadline)

    def chunk(self, work: float) -> "Budget":
        """The next ``work`` queries of this budget (anytime planners check their path between chunks)."""
        return Budget(self.counter, min(self.limit, self.counter.work + work), self.deadline)
