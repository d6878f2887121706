"""The ``andes`` simulator component and its registration hook."""
from __future__ import annotations

import concurrent.futures as cf
import logging
import multiprocessing as mp
import threading
from collections import Counter
from collections.abc import Mapping
from importlib import metadata
from typing import Any

import numpy as np

import fscuc
from fscuc import interrupt
from fscuc.errors import FscucError, ParamError, check_keys, choice, number
from fscuc.protocols import Progress, no_progress
from fscuc.system.sampler import check_points
from fscuc.types import Labels, OperatingPoints, System

log = logging.getLogger(__name__)

PLUGIN_VERSION = "0.2.0"  # 0.2: wecc179-wind loads at voltage exponent 0.5 (was 2)
MISSING = "the 'andes' simulator needs ANDES: pip install 'fscuc[andes]'"

#: Defaults of every parameter (see :meth:`AndesSimulator.check_params`).
DEFAULTS: dict[str, Any] = {
    "tstep_s": 1 / 16,  # trapezoid step: 1/32 moved nadirs by < 0.001 Hz, 0.1 lost samples
    "t_trip_s": 1.0,  # the unit trips here
    "t_end_s": 20.0,  # longest run
    "stop_after_nadir": True,  # stop once the nadir has passed (else run to t_end_s)
    "min_after_trip_s": 3.0,  # always simulate this long after the trip ...
    "extend_s": 0.5,  # ... then on in these steps until the nadir is hold_s old and the COI
    "hold_s": 1.0,  # frequency is rising again
    "timeout_s": 60.0,  # wall-clock guard per sample
    "processes": 2,
    "load_damping": True,  # frequency-dependent loads (FLoad) with system.load_damping_pu
    "spike_s": 0.2,  # bus-frequency samples this soon after the trip are not a nadir
    "rocof_window_s": 0.125,  # RoCoF = COI frequency change over this window after the trip
    "qss": "equilibrium",  # settled frequency of the model's static balance, or "end" of run
    "diverged_hz": 10.0,  # a COI deviation beyond this is divergence, not a label
    "out_of_step_deg": 180.0,  # angle spread of the remaining machines: loss of synchronism
    # voltage exponent of the active load, 0 constant power .. 2 constant impedance; None:
    # the case's (ieee39 0, wecc 2: wecc_full's power flow needs it, see fscuc_andes.bases)
    "load_voltage_exponent": None,
}


def _andes_version() -> str | None:
    try:
        return metadata.version("andes")
    except metadata.PackageNotFoundError:
        return None


def _require_andes() -> None:
    try:
        import andes  # noqa: F401, PLC0415 - lazy: the plugin must import without ANDES
    except ImportError as exc:
        raise FscucError(MISSING) from exc


# Worker state: set once per process by the pool initializer, so tasks stay small.
_WORKER: dict[str, Any] = {}


def _init_worker(system: System, params: dict[str, Any]) -> None:
    _WORKER["system"], _WORKER["params"] = system, params


def _run_task(task: tuple[int, dict[str, Any]]) -> tuple[int, dict[str, Any]]:
    from fscuc_andes.model import simulate_point  # noqa: PLC0415 - imports ANDES

    i, point = task
    return i, simulate_point(_WORKER["system"], point, _WORKER["params"])


def _points(points: OperatingPoints):
    for i in range(len(points)):
        yield i, {"commitment": points.commitment[i], "dispatch_mw": points.dispatch_mw[i],
                  "wind_mw": points.wind_mw[i], "load_mw": float(points.load_mw[i]),
                  "tripped": int(points.tripped[i])}


class AndesSimulator:
    """Full-order reference simulator: ANDES 2 time-domain runs of ieee39_full or wecc_full.

    Slow (about a second per sample) but models what the swing equation leaves out: AC network,
    sub-transient machines, exciters and PSS, per-bus frequency.  See :mod:`fscuc_andes.model`
    for how the fscuc System is written onto the ANDES case.
    """

    name = "andes"
    # The ANDES version is part of the cache key: an upgrade recomputes the labels.
    version = f"{PLUGIN_VERSION}+andes{_andes_version() or '-missing'}"

    def check_params(self, params: Mapping[str, Any]) -> dict[str, Any]:
        """Parameters (all optional; defaults and meaning in :data:`DEFAULTS`).

        Raises :class:`~fscuc.errors.FscucError` if ANDES is not installed, and
        :class:`~fscuc.errors.ParamError` naming the key for an unknown key or a bad value.
        """
        _require_andes()
        p = dict(params)
        check_keys(p, DEFAULTS)
        out: dict[str, Any] = {}
        out["tstep_s"] = number(p, "tstep_s", DEFAULTS["tstep_s"], lo=1e-3, hi=0.1)
        out["t_trip_s"] = number(p, "t_trip_s", DEFAULTS["t_trip_s"], lo=0.1, hi=10.0)
        out["min_after_trip_s"] = number(p, "min_after_trip_s", DEFAULTS["min_after_trip_s"],
                                         lo=0.5, hi=60.0)
        out["t_end_s"] = number(p, "t_end_s", DEFAULTS["t_end_s"],
                                lo=out["t_trip_s"] + 0.5, hi=600.0)
        stop = p.get("stop_after_nadir", DEFAULTS["stop_after_nadir"])
        if not isinstance(stop, bool):
            raise ParamError("stop_after_nadir", f"expected true or false, got {stop!r}")
        out["stop_after_nadir"] = stop
        out["extend_s"] = number(p, "extend_s", DEFAULTS["extend_s"], lo=0.1, hi=60.0)
        out["hold_s"] = number(p, "hold_s", DEFAULTS["hold_s"], lo=0.0, hi=60.0)
        out["timeout_s"] = number(p, "timeout_s", DEFAULTS["timeout_s"], lo=0.0, lo_open=True,
                                  hi=3600.0)
        out["processes"] = number(p, "processes", DEFAULTS["processes"], lo=1, hi=256,
                                  integer=True)
        load_damping = p.get("load_damping", DEFAULTS["load_damping"])
        if not isinstance(load_damping, bool):
            raise ParamError("load_damping", f"expected true or false, got {load_damping!r}")
        out["load_damping"] = load_damping
        out["spike_s"] = number(p, "spike_s", DEFAULTS["spike_s"], lo=0.0, hi=1.0)
        out["rocof_window_s"] = number(p, "rocof_window_s", DEFAULTS["rocof_window_s"],
                                       lo=0.05, hi=out["min_after_trip_s"])
        out["qss"] = choice(p, "qss", ("equilibrium", "end"), DEFAULTS["qss"])
        out["diverged_hz"] = number(p, "diverged_hz", DEFAULTS["diverged_hz"], lo=0.05,
                                    hi=50.0)
        out["out_of_step_deg"] = number(p, "out_of_step_deg", DEFAULTS["out_of_step_deg"],
                                        lo=30.0, hi=3600.0)
        if p.get("load_voltage_exponent") is not None:  # only when set: cache keys stand
            # wecc179-wind, 31 points (session 15): swing - andes bias -0.160 Hz at 2
            # (voltage sag sheds constant-impedance load), -0.049 at 1, +0.028 at 0; the
            # case runs at 0.5 (bases.WECC: 207 points, MAE 0.034 Hz, bias +0.007 Hz)
            out["load_voltage_exponent"] = number(p, "load_voltage_exponent", 0.0, lo=0.0,
                                                  hi=2.0)
        return out

    def simulate(
        self,
        system: System,
        points: OperatingPoints,
        params: Mapping[str, Any],
        progress: Progress = no_progress,
    ) -> Labels:
        """Trip ``points.tripped[i]`` at ``t_trip_s`` for every point, ``processes`` at a time.

        A point whose power flow fails, whose run diverges, loses synchronism or exceeds
        ``timeout_s`` comes back ``converged=False`` with NaN metrics.
        """
        params = self.check_params(params)
        check_points(system, points)  # an invalid point is the caller's error, not a sample's
        if np.any(system.wind.synthetic_h_s > 0) or np.any(system.wind.droop_r_pu > 0):
            log.warning("andes: wind farms are static PV injections; the case's synthetic "
                        "inertia / droop is not modelled")
        n = len(points)
        labels = Labels(
            nadir_hz=np.full(n, np.nan), coi_nadir_hz=np.full(n, np.nan),
            rocof_hz_s=np.full(n, np.nan), qss_hz=np.full(n, np.nan),
            t_nadir_s=np.full(n, np.nan), nadir_bus=np.full(n, -1, dtype=np.int64),
            converged=np.zeros(n, dtype=bool), wall_s=np.zeros(n),
            simulator=self.name, simulator_version=self.version)
        progress(0, total=n)
        failures: Counter[str] = Counter()
        for i, res in self._run(system, points, params):
            if not res["converged"]:
                failures[res.get("reason") or "worker lost"] += 1
                log.debug("andes sample %d unconverged: %s", i, res.get("reason"))
            else:
                for key in ("nadir_hz", "coi_nadir_hz", "rocof_hz_s", "qss_hz", "t_nadir_s"):
                    getattr(labels, key)[i] = res[key]
                labels.nadir_bus[i] = res["nadir_bus"]
                labels.converged[i] = True
            labels.wall_s[i] = res["wall_s"]
            progress(1, converged=int(labels.converged.sum()))
        if failures:
            log.info("andes: %d of %d samples unconverged (%s)", sum(failures.values()), n,
                     "; ".join(f"{k}: {v}" for k, v in failures.most_common()))
        return labels

    def _run(self, system, points, params):
        tasks = list(_points(points))
        processes = min(params["processes"], max(len(tasks), 1))
        if processes == 1:
            _init_worker(system, params)
            for task in tasks:
                yield _run_task(task)
            return
        ctx = mp.get_context(_start_method())
        done: set[int] = set()
        try:
            with cf.ProcessPoolExecutor(processes, mp_context=ctx, initializer=_init_worker,
                                        initargs=(system, params)) as pool:
                try:
                    with interrupt.deferred():  # the first submit starts the workers
                        futures = {pool.submit(_run_task, task): task[0] for task in tasks}
                    for fut in cf.as_completed(futures):
                        i = futures[fut]
                        try:
                            res = fut.result()[1]
                        except cf.process.BrokenProcessPool:
                            raise
                        except Exception:  # noqa: BLE001 - a lost task is an unconverged sample
                            res = {"converged": False, "wall_s": 0.0}
                        done.add(i)
                        yield i, res
                except BaseException:
                    # an interrupt (or a caller that stops reading) must not wait for every
                    # queued trip: the pool's exit would run them all (measured: 80 trips)
                    pool.shutdown(wait=True, cancel_futures=True)
                    raise
        except cf.process.BrokenProcessPool:
            # A worker died (killed for memory, a crash in native code): finish in-process.
            _init_worker(system, params)
            for task in tasks:
                if task[0] not in done:
                    yield _run_task(task)


def _start_method() -> str:
    """fork where the OS has it and this process runs one thread: workers start in
    milliseconds with ANDES already imported, and callers need no ``if __name__ ==
    "__main__"`` guard (spawn re-imports ``__main__``).  A fork of a threaded process can
    deadlock in the child on a lock another thread held (measured: pytest-xdist workers,
    which run an I/O thread, hung in test_andes): then a fork server, single-threaded, with
    ANDES preloaded; spawn where neither exists."""
    methods = mp.get_all_start_methods()
    if "fork" in methods and threading.active_count() == 1:
        return "fork"
    if "forkserver" in methods:
        mp.set_forkserver_preload(["fscuc_andes.model"])
        return "forkserver"
    return "spawn"


_SIMULATOR = AndesSimulator()


@fscuc.hookimpl
def fscuc_register_simulators(register):
    register(_SIMULATOR)


__all__ = ["AndesSimulator", "DEFAULTS", "fscuc_register_simulators"]
