"""The ``swing`` simulator component and its hook implementation."""
from __future__ import annotations

from collections.abc import Mapping
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np

import fscuc
from fscuc.errors import ParamError, check_keys, choice, number
from fscuc.protocols import Progress, no_progress
from fscuc.system.sampler import check_points
from fscuc.types import Labels, OperatingPoints, System
from fscuc_swing import model

PARAMS = ("t_end_s", "dt_s", "t_trip_s", "stop_after_nadir", "hold_s", "settle_hz", "qss",
          "wind_response", "batch_size", "buses", "threads")


class SwingSimulator:
    """Multi-machine swing equations with governors on a Kron-reduced DC network."""

    name = "swing"
    version = "1.0"

    def check_params(self, params: Mapping[str, Any]) -> dict[str, Any]:
        """Parameters (all optional):

        ``t_end_s`` (20) end of the run, s from the start (the trip is at ``t_trip_s``, 1);
        ``dt_s`` (0.025) RK4 step (nadirs within 0.35 mHz of a 5 ms step on ieee39-wind);
        ``stop_after_nadir`` (true) stop a sample once its nadir lies ``hold_s`` (1.0) behind,
        frequency has recovered by ``settle_hz`` (0.002, or 5 % of a smaller dip) and the COI is
        rising (with hold_s = 1 the labels equal full 20 s runs on 2,267 samples tested);
        ``qss`` ("equilibrium": the model's exact settled frequency, or "end": COI frequency at
        the end of the run); ``wind_response`` ("system": the case's synthetic inertia and
        droop, or "none"); ``batch_size`` (2048) samples per vectorised batch (memory; with many
        units also at most :func:`fscuc_swing.model.cache_batch`, for the cache);
        ``buses`` ("terminals": watch only online machines' terminal buses, which is exact
        for the minimum, see :func:`fscuc_swing.model.prepare`; or "all"); ``threads`` (2)
        batches simulated at once (numpy releases the GIL, so threads use several cores;
        results do not depend on it).
        """
        p = dict(params or {})
        check_keys(p, PARAMS)
        out: dict[str, Any] = {}
        out["t_trip_s"] = number(p, "t_trip_s", 1.0, lo=0.0)
        out["t_end_s"] = number(p, "t_end_s", 20.0, lo=out["t_trip_s"], lo_open=True, hi=600.0)
        out["dt_s"] = number(p, "dt_s", 0.025, lo=0.0, lo_open=True, hi=0.05)
        stop = p.get("stop_after_nadir", True)
        if not isinstance(stop, bool):
            raise ParamError("stop_after_nadir", f"expected true or false, got {stop!r}")
        out["stop_after_nadir"] = stop
        out["hold_s"] = number(p, "hold_s", 1.0, lo=0.0)
        out["settle_hz"] = number(p, "settle_hz", 0.002, lo=0.0)
        out["qss"] = choice(p, "qss", ("equilibrium", "end"), "equilibrium")
        out["wind_response"] = choice(p, "wind_response", ("system", "none"), "system")
        out["batch_size"] = number(p, "batch_size", 2048, lo=1, integer=True)
        out["buses"] = choice(p, "buses", ("terminals", "all"), "terminals")
        out["threads"] = number(p, "threads", 2, lo=1, hi=64, integer=True)
        return out

    def simulate(self, system: System, points: OperatingPoints, params: Mapping[str, Any],
                 progress: Progress = no_progress) -> Labels:
        p = self.check_params(params)
        check_points(system, points)
        n = len(points)
        batch = min(p["batch_size"], model.cache_batch(system.units.count))
        # Contiguous chunks: at least one per thread, none above batch_size (or cache_batch).
        n_chunks = max(p["threads"], -(-n // batch)) if n else 0
        bounds = np.linspace(0, n, n_chunks + 1).round().astype(int) if n else np.zeros(1, int)
        slices = [slice(a, b) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]

        def run(sl: slice) -> dict[str, np.ndarray]:
            chunk = OperatingPoints(
                commitment=points.commitment[sl], dispatch_mw=points.dispatch_mw[sl],
                wind_mw=points.wind_mw[sl], load_mw=points.load_mw[sl],
                tripped=points.tripped[sl])
            try:
                with np.errstate(all="ignore"):
                    return model.simulate_arrays(
                        system, chunk, t_end_s=p["t_end_s"], dt_s=p["dt_s"],
                        t_trip_s=p["t_trip_s"], stop_after_nadir=p["stop_after_nadir"],
                        hold_s=p["hold_s"], settle_hz=p["settle_hz"], qss=p["qss"],
                        wind_response=p["wind_response"] == "system",
                        all_buses=p["buses"] == "all")
            except np.linalg.LinAlgError:  # a singular network: report, never raise
                m = sl.stop - sl.start
                res = {k: np.full(m, np.nan) for k in ("nadir_hz", "coi_nadir_hz", "rocof_hz_s",
                                                       "qss_hz", "t_nadir_s", "wall_s")}
                res["nadir_bus"] = np.zeros(m, dtype=np.int64)
                res["converged"] = np.zeros(m, dtype=bool)
                return res

        parts: list[dict[str, np.ndarray]] = []
        with ThreadPoolExecutor(max_workers=p["threads"]) as pool:
            for sl, res in zip(slices, pool.map(run, slices)):
                parts.append(res)
                progress(sl.stop - sl.start, total=n)
        cat = {k: np.concatenate([r[k] for r in parts]) if parts else np.zeros(0)
               for k in ("nadir_hz", "coi_nadir_hz", "rocof_hz_s", "qss_hz", "t_nadir_s",
                         "nadir_bus", "converged", "wall_s")}
        return Labels(**cat, simulator=self.name, simulator_version=self.version)


@fscuc.hookimpl
def fscuc_register_simulators(register) -> None:
    register(SwingSimulator())
