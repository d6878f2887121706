"""Stop a HiGHS MIP (through python-mip) once its dual bound reaches a target.

A no-good round's MILP only has to show that no commitment costs less than the proof's
threshold; HiGHS itself runs on to its gap, and through python-mip it ignores a cutoff
(``objective_bound``) and a cutoff row made it slower (session 16).  HiGHS' MIP-interrupt
callback ends the solve the moment the dual bound passes the target.  The callback reads the
bound through ``Highs_getCallbackDataOutItem`` (by name, so the struct's layout, which changed
between HiGHS releases, does not matter) and sets ``user_interrupt``, the data-in struct's
first field in every release.  Where the library lacks that function (older releases),
:func:`stop_at_bound` is a no-op and the solve runs as before.
"""
from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Iterator

_CDEF = """
typedef void (*stop_cb)(int, const char*, const void*, void*, void*);
int Highs_setCallback(void* highs, stop_cb user_callback, void* user_callback_data);
int Highs_startCallback(void* highs, const int callback_type);
int Highs_stopCallback(void* highs, const int callback_type);
const void* Highs_getCallbackDataOutItem(const void* data_out, const char* item_name);
"""
#: ``kHighsCallbackMipInterrupt`` (the same value in every HiGHS release with callbacks).
MIP_INTERRUPT = 6

_lib: list = []  # [(ffi, lib)] once loaded, [None] when HiGHS has no usable callback API


def _load():
    if not _lib:
        try:
            import cffi
            import mip.highs as mh

            ffi = cffi.FFI()
            ffi.cdef(_CDEF)
            lib = ffi.dlopen(mh.libfile)
            lib.Highs_getCallbackDataOutItem  # noqa: B018 - absent in older releases
            _lib.append((ffi, lib))
        except Exception:  # noqa: BLE001 - no callback: the solve runs to its own end
            _lib.append(None)
    return _lib[0]


@contextlib.contextmanager
def stop_at_bound(model, target: float | Callable[[], float],
                  below: float | Callable[[], float] | None = None,
                  quit: Callable[[], bool] | None = None) -> Iterator[dict]:
    """Within the block, a HiGHS ``mip.Model``'s MIP solve (a minimisation) stops once its
    dual bound reaches ``target``; or, with ``below`` (a bound), once it has a solution
    under ``target`` and its dual bound has reached ``below`` (-inf: at once); or once
    ``quit()`` is true.  ``target`` and ``below`` may be functions, read at every check
    (another thread may move them).  Yields a dict whose ``"stopped"`` is then ``"bound"``,
    ``"below"`` or ``"quit"`` (else None).  Models of other solvers are left alone."""
    state: dict = {"stopped": None}
    loaded = _load()
    solver = getattr(model, "solver", None)
    if loaded is None or type(solver).__name__ != "SolverHighs":
        yield state
        return
    ffi, lib = loaded
    highs = ffi.cast("void*", _address(solver._model))
    aim = target if callable(target) else (lambda: target)
    wait = below if callable(below) else (lambda: below)

    def value(data_out, name: bytes) -> float:
        item = lib.Highs_getCallbackDataOutItem(data_out, name)
        return math.nan if item == ffi.NULL else float(ffi.cast("double*", item)[0])

    @ffi.callback("void(int, const char*, const void*, void*, void*)", onerror=_ignore)
    def on_event(kind, _message, data_out, data_in, _user):
        if kind != MIP_INTERRUPT or data_out == ffi.NULL or data_in == ffi.NULL:
            return
        try:
            check(data_out, data_in)
        except BaseException as exc:  # noqa: BLE001 - Ctrl-C lands here: stop, raise after
            state["raised"] = exc
            ffi.cast("int*", data_in)[0] = 1

    def check(data_out, data_in):
        goal = float(aim())
        if quit is not None and quit():
            state["stopped"] = "quit"
        elif (dual := value(data_out, b"mip_dual_bound")) >= goal:
            state["stopped"] = "bound"
        elif below is not None and math.isfinite(goal) and dual >= float(wait()) and \
                value(data_out, b"mip_primal_bound") < goal:
            state["stopped"] = "below"
        else:
            return
        ffi.cast("int*", data_in)[0] = 1  # user_interrupt

    status = solver.get_status

    def get_status():
        # python-mip maps no status to HiGHS' "interrupted" (17): as after a time limit
        try:
            return status()
        except KeyError:
            import mip

            return mip.OptimizationStatus.FEASIBLE if solver._has_primal_solution() \
                else mip.OptimizationStatus.NO_SOLUTION_FOUND

    lib.Highs_setCallback(highs, on_event, ffi.NULL)
    lib.Highs_startCallback(highs, MIP_INTERRUPT)
    solver.get_status = get_status
    try:
        yield state
    finally:
        del solver.get_status
        lib.Highs_stopCallback(highs, MIP_INTERRUPT)
        lib.Highs_setCallback(highs, ffi.NULL, ffi.NULL)
    if "raised" in state:  # a signal's KeyboardInterrupt, raised in the callback
        raise state.pop("raised")


def _ignore(*_args) -> None:
    """A failing check lets the solve go on (cffi would print a traceback)."""


def _address(ptr) -> int:
    """The address of a cdata pointer of another cffi FFI (python-mip's)."""
    import mip.highs as mh

    return int(mh.ffi.cast("uintptr_t", ptr))
