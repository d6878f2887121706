"""Reliability: faulty plugins, interruption and resume, concurrent readers and runs."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import duckdb
import numpy as np
import pytest

import fscuc
from fscuc.plugins import load_registry
from fscuc.runner import run_study
from fscuc.study import load_study
from fscuc.types import Layer, TrainedModel

TINY = Path(__file__).parent / "data" / "tiny.toml"


class FaultyPlugin:
    """Components that misbehave in the ways plugins do in practice."""

    @fscuc.hookimpl
    def fscuc_register_simulators(self, register):
        class NaNSim:
            name, version = "nan-swing", "0"

            def check_params(self, params):
                return dict(params)

            def simulate(self, system, points, params, progress=None):
                swing = load_registry().get("simulator", "swing")
                labels = swing.simulate(system, points, swing.check_params({}))
                labels.nadir_hz[::3] = np.nan  # every third sample blows up ...
                labels.converged[::3] = False  # ... and says so (else: a plugin error)
                return labels

        class Raising:
            name, version = "raising", "0"

            def check_params(self, params):
                return dict(params)

            def simulate(self, system, points, params, progress=None):
                raise RuntimeError("solver library crashed")

        register(NaNSim())
        register(Raising())

    @fscuc.hookimpl
    def fscuc_register_predictors(self, register):
        class Diverging:
            name, version, uses_loss = "diverging", "0", False

            def check_params(self, params):
                return dict(params)

            def fit(self, x_train, y_train, x_val, y_val, **kw):
                w = np.full((1, x_train.shape[1]), np.nan)
                return TrainedModel("diverging", [Layer(w, np.zeros(1))], "nadir_hz", 49.2)

        class InterruptedInside:
            """A library that swallows the KeyboardInterrupt of a signal and fails later
            (torch's lazy sympy import, half done, then AttributeError)."""
            name, version, uses_loss = "interrupted-inside", "0", False

            def check_params(self, params):
                return dict(params)

            def fit(self, x_train, y_train, x_val, y_val, **kw):
                try:
                    os.kill(os.getpid(), signal.SIGINT)
                    time.sleep(1.0)  # the handler runs here
                except KeyboardInterrupt:
                    pass
                raise AttributeError("module 'sympy' has no attribute 'printing'")

        register(Diverging())
        register(InterruptedInside())

    @fscuc.hookimpl
    def fscuc_register_backends(self, register):
        class Crashing:
            name, version = "crashing", "0"

            def check_params(self, params):
                return dict(params)

            def new_model(self, name):
                return load_registry().get("backend", "cbc").new_model(name)

            def optimize(self, model, **kw):
                raise MemoryError("backend ran out of memory")

        register(Crashing())


def _run_with(tmp_path, text: str):
    path = tmp_path / "study.toml"
    path.write_text(text)
    reg = load_registry(extra={"faulty": FaultyPlugin()})
    summary = run_study(load_study(path, reg), reg, tmp_path / "s.duckdb")
    con = duckdb.connect(str(tmp_path / "s.duckdb"), read_only=True)
    return summary, con


def test_unconverged_nan_labels_are_kept_and_training_goes_on(tmp_path):
    summary, con = _run_with(tmp_path, TINY.read_text().replace('"swing"', '"nan-swing"', 1))
    n, conv = con.execute("SELECT count(*), sum(converged::INT) FROM samples").fetchone()
    assert n == 160 and conv == 160 - 54
    assert con.execute("SELECT count(*) FROM models").fetchone()[0] == 2
    assert not summary.failed


def test_raising_simulator_is_recorded_and_the_study_goes_on(tmp_path):
    text = TINY.read_text().replace('"swing"', '"raising"', 1)
    text += '\n[validation]\nsimulators = ["swing"]\n'
    summary, con = _run_with(tmp_path, text)
    fails = con.execute("SELECT stage, item, plugin, error FROM failures").fetchall()
    assert ("dataset", "dataset", "raising") == fails[0][:3]
    assert "solver library crashed" in fails[0][3]
    # The case without a predictor is still solved and validated.
    assert con.execute("SELECT status FROM solves WHERE case_name = 'a'").fetchone()[0] \
        == "optimal"
    assert con.execute("SELECT count(*) FROM validations").fetchone()[0] == 1
    assert {"dataset:dataset", "solve:b", "solve:floor"} <= set(summary.failed)


def test_diverging_predictor_is_recorded(tmp_path):
    text = TINY.read_text().replace('predictor = "inertia-floor"', 'predictor = "diverging"')
    summary, con = _run_with(tmp_path, text)
    err = con.execute("SELECT plugin, error FROM failures WHERE stage = 'train'").fetchone()
    assert err[0] == "diverging" and "non-finite" in err[1]
    assert con.execute("SELECT count(*) FROM models").fetchone()[0] == 1
    assert con.execute("SELECT count(*) FROM model_layers WHERE model_key NOT IN "
                       "(SELECT model_key FROM models)").fetchone()[0] == 0


def test_a_failure_after_a_signal_is_an_interrupt_not_a_plugin_failure(tmp_path):
    from fscuc import interrupt

    text = TINY.read_text().replace('predictor = "inertia-floor"',
                                    'predictor = "interrupted-inside"')
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    interrupt.install()
    try:
        with pytest.raises(KeyboardInterrupt):
            _run_with(tmp_path, text)
        assert interrupt.requested()
    finally:
        interrupt.reset()
        signal.signal(signal.SIGINT, before[0])
        signal.signal(signal.SIGTERM, before[1])
    con = duckdb.connect(str(tmp_path / "s.duckdb"), read_only=True)
    assert con.execute("SELECT count(*) FROM failures").fetchone()[0] == 0


def test_crashing_backend_is_recorded(tmp_path):
    text = TINY.read_text().replace('backend = "cbc"', 'backend = "crashing"')
    summary, con = _run_with(tmp_path, text)
    rows = con.execute("SELECT status, message FROM solves").fetchall()
    fails = con.execute("SELECT plugin, error FROM failures WHERE stage = 'solve'").fetchall()
    # Either the MILP layer turned the crash into a stored status, or the runner recorded it;
    # a case proven infeasible before any solve (the inertia floor here: no commitment
    # reaches it) never calls the backend.
    recorded = [r for r in rows if r[0] == "error"] + [f for f in fails if f[0] == "crashing"]
    presolved = [r for r in rows if r[0] == "infeasible"
                 and "no commitment is predicted secure" in r[1]]
    assert len(recorded) >= 2 and len(recorded) + len(presolved) == 3, (rows, fails)
    assert con.execute("SELECT count(*) FROM models").fetchone()[0] == 2


# -- interruption ----------------------------------------------------------------------------

def _fscuc(args, cwd, **kw):
    return subprocess.Popen([sys.executable, "-m", "fscuc", *args], cwd=cwd,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def _content(db: Path):
    con = duckdb.connect(str(db), read_only=True)
    try:
        return {t: con.execute(q).fetchall() for t, q in {
            "samples": "SELECT * EXCLUDE (wall_s) FROM samples ORDER BY ALL",
            "layers": "SELECT * FROM model_layers ORDER BY ALL",
            "schedules": "SELECT * FROM schedules ORDER BY ALL",
            "items": "SELECT stage, item, key FROM study_items ORDER BY ALL",
            "checks": "SELECT * FROM validation_checks ORDER BY ALL",
        }.items()}
    finally:
        con.close()


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    d = tmp_path_factory.mktemp("ref")
    p = _fscuc(["run", str(TINY), "--db", "ref.duckdb", "-q", "--no-report"], d)
    out, err = p.communicate(timeout=600)
    assert p.returncode == 0, err
    return _content(d / "ref.duckdb")


@pytest.mark.parametrize("sig,delay_s", [(signal.SIGINT, 3.5), (signal.SIGTERM, 6.0),
                                         (signal.SIGINT, 9.0)])
def test_interrupt_then_resume_matches_uninterrupted(reference, tmp_path, sig, delay_s):
    p = _fscuc(["run", str(TINY), "--db", "x.duckdb", "-q", "--no-report"], tmp_path)
    time.sleep(delay_s)
    p.send_signal(sig)
    out, err = p.communicate(timeout=600)
    if p.returncode != 0:  # interrupted (else it finished before the signal)
        assert p.returncode == 130, err
        assert "Traceback" not in err and "interrupted" in err
        assert len(err.strip().splitlines()) == 1
    p = _fscuc(["run", str(TINY), "--db", "x.duckdb", "-q", "--no-report"], tmp_path)
    out, err = p.communicate(timeout=600)
    assert p.returncode == 0, err
    assert _content(tmp_path / "x.duckdb") == reference


def test_a_signal_while_a_child_starts_leaves_no_traceback_from_the_child():
    """Seen in CI: SIGINT 3.5 s into the tiny study cut the isolated solve's start in half:
    the parent closed the task pipe unwritten, and the spawned child (never killed: a failed
    ``start()`` leaves no handle) printed ``EOFError: Ran out of input`` with a traceback
    under the one-line "interrupted".  The signal here lands right after the child is
    spawned, before its task is written."""
    code = ("import os, signal\nimport multiprocessing.util as mp_util\n"
            "from fscuc import interrupt, isolate\n"
            "spawn = mp_util.spawnv_passfds\n"
            "def spawn_then_signal(*a, **k):\n"
            "    pid = spawn(*a, **k)\n"
            "    if 'spawn_main' in str(a):  # the child, not the resource tracker\n"
            "        os.kill(os.getpid(), signal.SIGINT)\n"
            "    return pid\n"
            "mp_util.spawnv_passfds = spawn_then_signal\n"
            "interrupt.install()\n"
            "try:\n"
            "    isolate.call(isolate._tail, '/nonexistent')\n"
            "except KeyboardInterrupt:\n"
            "    print('interrupted', interrupt.requested())\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120)  # returns once the child, too, has closed stderr
    assert p.stdout.strip() == "interrupted True", (p.stdout, p.stderr)
    assert "Traceback" not in p.stderr and "EOFError" not in p.stderr, p.stderr


def test_deferred_raises_the_interrupt_when_the_block_ends():
    from fscuc import interrupt

    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    interrupt.install()
    reached = []
    try:
        with pytest.raises(KeyboardInterrupt):
            with interrupt.deferred():
                with interrupt.deferred():
                    os.kill(os.getpid(), signal.SIGTERM)
                    time.sleep(0.05)
                    reached.append("inner")
                reached.append("outer")
        assert reached == ["inner", "outer"] and interrupt.requested()
    finally:
        interrupt.reset()
        signal.signal(signal.SIGINT, before[0])
        signal.signal(signal.SIGTERM, before[1])


def test_a_signal_after_a_finished_run_does_not_turn_it_into_a_kill():
    """Seen once: SIGINT at 9.0 s reached the tiny study just after it finished, during the
    interpreter's teardown, and the finished run ended with status -2.  The console script
    ignores both signals once main() has returned."""
    code = ("import os, signal, sys, time\nfrom fscuc.cli import entry\n"
            "sys.argv = ['fscuc', 'plugins', '--json']\nentry()\n"
            "os.kill(os.getpid(), signal.SIGINT)\nos.kill(os.getpid(), signal.SIGTERM)\n"
            "time.sleep(0.2)\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 0, p.stderr


# -- concurrency -----------------------------------------------------------------------------

def test_readers_and_a_second_run_while_a_study_writes(tmp_path):
    writer = _fscuc(["run", str(TINY), "--db", "c.duckdb", "-q", "--no-report"], tmp_path)
    try:
        deadline = time.time() + 60
        while not (tmp_path / "c.duckdb").exists() and time.time() < deadline:
            time.sleep(0.1)
        time.sleep(0.5)
        second = subprocess.run([sys.executable, "-m", "fscuc", "run", str(TINY), "--db",
                                 "c.duckdb", "-q"], cwd=tmp_path, capture_output=True,
                                text=True, timeout=120)
        assert second.returncode == 2 and "another `fscuc run`" in second.stderr
        ok = busy = 0
        for _ in range(4):
            r = subprocess.run([sys.executable, "-m", "fscuc", "sql", "SELECT count(*) FROM runs",
                                "--db", "c.duckdb", "--csv"], cwd=tmp_path,
                               capture_output=True, text=True, timeout=120)
            if r.returncode == 0:
                ok += 1
            else:
                assert r.returncode == 2 and "busy" in r.stderr, r.stderr
                assert len(r.stderr.strip().splitlines()) == 1
                busy += 1
        assert ok + busy == 4
    finally:
        out, err = writer.communicate(timeout=600)
    assert writer.returncode == 0, err


def test_a_stop_request_silences_later_warnings_until_reset():
    """After SIGINT/SIGTERM only "interrupted" is printed: a library re-imported after the
    signal cut its import short warns (torch, 10 lines); the next invocation warns again."""
    from fscuc import interrupt

    interrupt.reset()
    try:
        with pytest.raises(KeyboardInterrupt):
            interrupt._on_signal(signal.SIGTERM, None)
        assert interrupt.requested()
        with warnings.catch_warnings(record=True) as got:
            warnings.warn("after the stop request", UserWarning)
        assert got == []
    finally:
        interrupt.reset()
    with warnings.catch_warnings(record=True) as got:
        warnings.warn("a new invocation", UserWarning)
    assert [str(w.message) for w in got] == ["a new invocation"]
