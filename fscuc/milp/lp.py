"""Small dense LPs, solved by HiGHS in one C call.

Branch-and-check fits hundreds of tiny LPs per solve (envelope fits, hull cuts: 10-300
columns).  ``scipy.optimize.linprog`` spends about as long checking its options as HiGHS
spends solving them, so these go straight to HiGHS's C API through the library that
python-mip's HiGHS backend loads (``highsbox``); scipy is the fallback when that library is
missing.  Same solver, same answers (a test compares them).  Each thread keeps one HiGHS
instance with presolve off (``Highs_passLp`` replaces its model, basis and solution): 0.39 ms
per commitment-cost LP against 0.85 ms for ``Highs_lpCall``, which builds and presolves a new
instance per call (400 recorded LPs of the quick day, identical optima).
"""
from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

_MODEL_OPTIMAL = 7  # HighsModelStatus kOptimal
_MODEL_INFEASIBLE = 8  # kInfeasible


@dataclass
class LPResult:
    status: int  # 0 optimal, 1 anything else
    x: np.ndarray | None
    fun: float | None
    eq_duals: np.ndarray | None  # d fun / d b_eq
    ub_duals: np.ndarray | None  # d fun / d b_ub (<= 0)
    infeasible: bool = False  # proven infeasible (status 1 for that reason, not another)


def _highs():
    try:
        from mip.highs import ffi, highslib
        highslib.Highs_lpCall  # noqa: B018 (the symbol must exist)
        return ffi, highslib
    except Exception:  # no HiGHS library: scipy does it
        return None


_LIB = None
_LOCAL = threading.local()  # one HiGHS instance per thread (an instance is not thread-safe)


def _instance(ffi, lib):
    h = getattr(_LOCAL, "highs", None)
    if h is None:
        h = lib.Highs_create()
        lib.Highs_setBoolOptionValue(h, b"output_flag", 0)
        lib.Highs_setStringOptionValue(h, b"presolve", b"off")  # tiny LPs: pure overhead
        _LOCAL.highs = h
    return h


def linprog(c, A_ub=None, b_ub=None, A_eq=None, b_eq=None, lb=None, ub=None) -> LPResult:
    """min c.x s.t. A_ub x <= b_ub, A_eq x = b_eq, lb <= x <= ub (dense arrays; lb default 0,
    ub default +inf)."""
    global _LIB
    c = np.ascontiguousarray(c, dtype=np.float64)
    n = len(c)
    blocks, lo_rows, hi_rows = [], [], []
    n_ub = 0 if A_ub is None else len(A_ub)
    n_eq = 0 if A_eq is None else len(A_eq)
    if n_ub:
        blocks.append(np.asarray(A_ub, dtype=np.float64))
        lo_rows.append(np.full(n_ub, -np.inf))
        hi_rows.append(np.asarray(b_ub, dtype=np.float64))
    if n_eq:
        blocks.append(np.asarray(A_eq, dtype=np.float64))
        beq = np.asarray(b_eq, dtype=np.float64)
        lo_rows.append(beq)
        hi_rows.append(beq)
    lb = np.zeros(n) if lb is None else np.broadcast_to(np.asarray(lb, float), (n,)).copy()
    ub = np.full(n, np.inf) if ub is None else np.broadcast_to(np.asarray(ub, float), (n,)).copy()
    if _LIB is None:
        _LIB = _highs() or False
    if not _LIB:
        return _scipy(c, A_ub, b_ub, A_eq, b_eq, lb, ub)
    ffi, lib = _LIB
    a = np.vstack(blocks) if blocks else np.zeros((0, n))
    m = a.shape[0]
    # column-wise, only the nonzeros
    nz = a.T != 0.0
    values = np.ascontiguousarray(a.T[nz])
    index = np.ascontiguousarray(np.nonzero(nz)[1].astype(np.int32))
    start = np.ascontiguousarray(np.r_[0, np.cumsum(nz.sum(axis=1))[:-1]].astype(np.int32))
    row_lo = np.ascontiguousarray(np.concatenate(lo_rows) if lo_rows else np.zeros(0))
    row_hi = np.ascontiguousarray(np.concatenate(hi_rows) if hi_rows else np.zeros(0))
    # HiGHS's infinity is IEEE inf: the bounds pass as they are
    lb, ub = np.ascontiguousarray(lb), np.ascontiguousarray(ub)
    x, col_dual = np.zeros(n), np.zeros(n)
    row_val, row_dual = np.zeros(m), np.zeros(m)
    status = np.zeros(1, dtype=np.int32)

    def ptr(arr, kind):
        return ffi.cast(kind, ffi.from_buffer(arr)) if arr.size else ffi.NULL

    d, i = "double*", "HighsInt*"
    h = _instance(ffi, lib)
    rc = lib.Highs_passLp(h, n, m, int(values.size), 1, 1, 0.0, ptr(c, d), ptr(lb, d),
                          ptr(ub, d), ptr(row_lo, d), ptr(row_hi, d), ptr(start, i),
                          ptr(index, i), ptr(values, d))
    if rc >= 0:
        rc = lib.Highs_run(h)
        # the run started HiGHS's process-wide scheduler with this instance's thread count;
        # a model asking another count (python-mip's, `[uc] threads`) would then fail to
        # run, so it is released as Highs_lpCall's instance released it
        lib.Highs_resetGlobalScheduler(1)
    if rc >= 0:
        status[0] = lib.Highs_getModelStatus(h)
        if int(status[0]) == _MODEL_OPTIMAL:
            lib.Highs_getSolution(h, ptr(x, d), ptr(col_dual, d), ptr(row_val, d),
                                  ptr(row_dual, d))
    if rc < 0 or int(status[0]) != _MODEL_OPTIMAL:
        return LPResult(1, None, None, None, None,
                        infeasible=rc >= 0 and int(status[0]) == _MODEL_INFEASIBLE)
    return LPResult(0, x, float(c @ x), row_dual[n_ub:].copy(), row_dual[:n_ub].copy())


def _scipy(c, A_ub, b_ub, A_eq, b_eq, lb, ub) -> LPResult:
    from scipy.optimize import linprog as sp
    res = sp(c, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=b_eq,
             bounds=list(zip(np.where(np.isinf(lb), None, lb), np.where(np.isinf(ub), None, ub))),
             method="highs")
    if res.status != 0:
        return LPResult(1, None, None, None, None, infeasible=res.status == 2)
    eq = res.eqlin.marginals if A_eq is not None else np.zeros(0)
    ineq = res.ineqlin.marginals if A_ub is not None else np.zeros(0)
    return LPResult(0, res.x, float(res.fun), np.asarray(eq), np.asarray(ineq))


#: A commitment-cost MILP that has not finished in this long fails (its caller keeps the LP
#: cost, still a bound); the Fig. 5 day's take 90 ms on average.
MILP_LIMIT_S = 5.0


def milp(c, A_ub, b_ub, A_eq, b_eq, lb, ub, integer) -> LPResult:
    """:func:`linprog` with the columns ``integer`` ([n] bool) integral: the commitment
    costs' exact columns (a few binaries each), by scipy's HiGHS MILP; no duals."""
    from scipy.optimize import LinearConstraint, Bounds
    from scipy.optimize import milp as sp_milp

    cons = []
    if A_ub is not None and len(A_ub):
        cons.append(LinearConstraint(np.asarray(A_ub, float), -np.inf, np.asarray(b_ub, float)))
    if A_eq is not None and len(A_eq):
        beq = np.asarray(b_eq, float)
        cons.append(LinearConstraint(np.asarray(A_eq, float), beq, beq))
    res = sp_milp(np.asarray(c, float), constraints=cons, bounds=Bounds(lb, ub),
                  integrality=np.asarray(integer, dtype=np.int8),
                  options={"mip_rel_gap": 1e-9, "time_limit": MILP_LIMIT_S})
    if res.status != 0 or res.x is None:
        return LPResult(1, None, None, None, None, infeasible=res.status == 2)
    # the dual bound, not the incumbent: the caller wants a lower bound
    low = getattr(res, "mip_dual_bound", None)
    fun = float(res.fun) if low is None or not np.isfinite(low) else min(float(res.fun), float(low))
    return LPResult(0, res.x, fun, None, None)
