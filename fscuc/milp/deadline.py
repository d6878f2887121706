"""The clock of one UC solve: every share of the ``[uc]`` time limit, named in one table.

A solve builds one :class:`Deadline` when it starts; every part of it (the heuristic start,
the build's envelope cuts, root rounds, the root LP, the stricter start, the repairs, the
masters, the polish LPs) takes its time from it, by name, so what each part may use is read
here and nowhere else.  Shares are of the whole limit unless the comment says otherwise.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

#: Every fraction of the time limit a solve hands out.  The heuristic start's own share is
#: the ``[uc] start_time_frac`` setting (0.25 by default).
SHARES: dict[str, float] = {
    # every-online-unit check: times start_time_frac; its masters polish into secure
    # schedules, so the start is only the shed cap and a fallback incumbent
    "start_short": 0.4,
    # of the heuristic start's own budget: the case (a) solve, then each repair round gets
    # this share of what the start has left
    "start_case_a": 0.5,
    "start_round": 0.5,
    # envelope cuts may use the build until this share; past it they are skipped
    "cut_build": 0.4,
    # tight/paper: root envelope separation at most this long ...
    "separation": 0.15,
    # ... and every formulation's root rounds end by this share
    "root_rounds_end": 0.5,
    # the root LP (its bound is kept as a valid bound)
    "root_lp": 0.1,
    # check, largest-unit: the every-online-unit sub-solve whose schedule is a start
    "stricter_start": 0.1,
    # check, largest-unit: what each master leaves for the repair of its commitment
    "repair_reserve": 0.1,
    # tight with multi-input features: the lazy repair of the start's case (a) schedule
    "repair_start": 1.0 / 3.0,
    # check-lazy: the commitment-cost bound (fscuc.milp.commit_costs), the last part of the
    # time left after the start's repair (the loop before it finds the schedules)
    "commit_costs": 0.5,
    # ... and of what is left when it starts, the polish of its commitment at the end
    "commit_cost_polish": 0.15,
    # ... or, when the base repair left an incumbent, the bound runs first and leaves this
    # share of the time left to its polish and the loop after it
    "commit_cost_loop": 0.1,
    # check beyond 12 units: the start's repair rounds from a master's schedule that does
    # not polish secure, at most
    "large_repair": 0.15,
    # ... its static rows' certification MILPs (the envelopes past it are left out): on
    # wecc179-wind every-online-unit [32] its three hour groups took 72 s (docs/milp.md);
    # check-lazy's headroom rows beyond 12 units take theirs from the same share
    "certify": 0.25,
    # ... and each of its masters at most this share of the time left when it starts
    "large_master": 0.5,
    # ... and the local search from each new incumbent (fscuc.milp.branch_check) at most
    "large_improve": 0.05,
    # check-lazy: a round's polish at most
    "lazy_polish": 0.25,
    # check-lazy: one repair, as a share of the time *left* (at short limits the repair is
    # where the incumbent comes from)
    "lazy_repair": 0.75,
}

#: Floors in seconds: a part never gets less than this, even past the deadline.
FLOORS_S: dict[str, float] = {
    "root_lp": 1.0,
    "stricter_start": 1.0,
    "solver": 1.0,  # the tight/paper MILP
    "master": 0.5,  # a branch-and-check master (and the loop's stop: less than this left)
    # an LP whose answer the solve returns or relies on (polish, secure polish, shed cap):
    # the remainder of the limit, at least this (their old fixed 30 s, so an LP that
    # finished before still does)
    "lp": 30.0,
}


@dataclass(frozen=True)
class Deadline:
    """``limit_s`` seconds of wall clock from ``t0`` (``time.perf_counter``)."""

    t0: float
    limit_s: float

    @classmethod
    def starting_now(cls, limit_s: float) -> "Deadline":
        return cls(time.perf_counter(), float(limit_s))

    @property
    def end(self) -> float:
        """The absolute deadline (``perf_counter`` time)."""
        return self.t0 + self.limit_s

    def share_s(self, name: str) -> float:
        """The named share of the limit, in seconds."""
        return SHARES[name] * self.limit_s

    def at(self, name: str) -> float:
        """The absolute time the named share of the limit ends (from ``t0``)."""
        return self.t0 + SHARES[name] * self.limit_s

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def left(self) -> float:
        """Seconds to the deadline (negative past it)."""
        return self.end - time.perf_counter()

    def lp_s(self) -> float:
        """The time limit of an LP whose answer counts: what is left, at least the floor."""
        return max(FLOORS_S["lp"], self.left())
