"""Sweep files: validation, the table, isolation of failing runs, resuming, and every executor agreeing."""
from __future__ import annotations

import json
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor

import numpy as np
import pytest

from symform import metrics, native, scenario, sweep
from symform.cli import main
from symform.errors import ScenarioError
from symform.simulate import simulate

# 0.02 s runs (200 steps): every run is a few milliseconds; what is tested is the bookkeeping
GRID = """
[sweep]
name = "grid"
protocols = ["COM"]          # one closed loop compiled per gain value: COM is the smallest
metrics = ["tracking_error_max", "consistency_error_rms", "tracking_error_max[2]"]

[set.simulation]
horizon = 0.02

[[axis]]
field = "gains.k_theta"
values = [500.0, 400.0]

[[axis]]
field = "initial.theta[2][1]"
linspace = [0.0, 0.1, 3]
"""


def random_sweep(runs: int, seed: int = 1) -> str:
    return f"""
[sweep]
name = "mc"
mode = "random"
runs = {runs}
seed = {seed}
protocols = ["SIDO"]

[set.simulation]
horizon = 0.02

[[axis]]
field = "initial.theta"
spread = 0.1
"""


def test_a_grid_sweep_is_a_table_with_a_column_per_axis_and_per_metric(tmp_path):
    sw = sweep.loads_sweep(GRID)
    table = sweep.run_sweep(sw, tmp_path)
    assert table.columns == ("run", "point", "protocol", "gains.k_theta", "initial.theta[2][1]", "status", "error",
                             "tracking_error_max", "consistency_error_rms", "tracking_error_max[2]")
    assert len(table.rows) == 2 * 3 and not table.failed
    assert table.column("gains.k_theta") == [500.0] * 3 + [400.0] * 3
    # one row against an independent simulation of the same scenario (same compiled code: equal doubles)
    row = table.rows[5]                                   # point 6: k_theta 400, theta[2].roll 0.1
    assert (row["point"], row["protocol"], row["initial.theta[2][1]"]) == (6, "COM", 0.1)
    sc = scenario.loads("[gains]\nk_theta = 400.0\n[simulation]\nhorizon = 0.02\n"
                        "[initial]\ntheta = [[0, 0, 0], [0.1, 0, 0], [0, 0, 0], [0, 0, 0]]\n")
    f = sc.formation("COM")
    res = simulate(f, f.initial_state(sc.theta0, sc.omega0), dt=sc.sim.dt, horizon=sc.sim.horizon,
                   sample_every=sc.sim.sample_every)
    m = metrics.compute(res, sc.sim.window_start, sc.sim.dtilde_threshold)
    assert row["tracking_error_max"] == max(max(d.tracking_error_max) for d in m.drones)
    assert row["tracking_error_max[2]"] == max(m.drone(2).tracking_error_max)
    assert row["consistency_error_rms"] == max(d.consistency_error_rms for d in m.drones)
    # the axis matters: a drone 2 started 0.1 rad off tracks worse than one started on the leader
    assert table.rows[5]["tracking_error_max[2]"] > 10 * table.rows[3]["tracking_error_max[2]"]
    # the table on disk: CSV and JSON hold the same doubles
    doc = json.loads((tmp_path / "table.json").read_text())
    assert doc["rows"] == [dict(r) for r in table.rows]
    assert (tmp_path / "table.csv").read_text() == table.to_csv()
    assert sweep.SweepTable.from_json((tmp_path / "table.json").read_text()).rows == table.rows
    # a heatmap per metric and protocol for a two-axis grid
    assert (tmp_path / "tracking_error_max_COM.png").stat().st_size > 1000


def test_a_sweep_file_names_every_problem_with_what_was_expected():
    bad = """
[sweep]
protocols = ["SIDO", "XX"]
metrics = ["foo"]
runs = 4
bogus = 1

[[axis]]
field = "gains.k_theta"
values = [-1.0, 2.0]

[[axis]]
field = "initial.theta"
spread = 0.1

[[axis]]
field = "nothere.x"
values = [1]
"""
    with pytest.raises(ScenarioError) as e:
        sweep.loads_sweep(bad, source="bad.toml")
    msg = str(e.value)
    for expected in ("sweep.bogus: expected one of the keys", "sweep.runs: expected no value in a grid sweep",
                     "sweep.metrics: expected names among", "received 'foo'",
                     "sweep.protocols: expected names among the scenario's protocols", "received 'XX'",
                     "axis[1].values = -1.0: gains.k_theta: expected positive finite",
                     "axis[2].spread: expected values, linspace or logspace in a grid sweep",
                     "axis[3].field: expected a field of the scenario document", "received 'nothere.x'"):
        assert expected in msg, expected
    assert "(7 problems)" in msg


#: Three runs, the second of which fails: drone 1 spun up to 1e200 rad/s about every axis (omega x J omega
#: overflows to non-finite values in the first steps).
FAILING_SWEEP = """
[sweep]
protocols = ["SIDO"]
[set.simulation]
horizon = 0.02
[[axis]]
field = "initial.omega[1]"
values = [[0.0, 0.0, 0.0], [1e200, 1e200, 1e200], [0.1, 0.0, 0.0]]
"""


def test_a_failing_run_is_a_row_with_its_error_and_the_others_go_on(tmp_path):
    # drone 1 spun up to 1e200 rad/s about every axis: omega x J omega overflows to non-finite values in the first steps
    text = FAILING_SWEEP
    table = sweep.run_sweep(sweep.loads_sweep(text), tmp_path)
    status = table.column("status")
    assert status == ["ok", "failed", "ok"]
    bad = table.rows[1]
    assert bad["error"].startswith("IntegrationError") and "drone 1" in bad["error"], bad["error"]
    assert bad["tracking_error_max"] is None
    assert table.rows[2]["tracking_error_max"] > 0
    assert "failed" in (tmp_path / "table.csv").read_text()


class _Interrupt:
    """A progress hook that presses Ctrl-C once ``after`` runs have finished (synchronised on the count)."""

    def __init__(self, after):
        self.after, self.done, self.total = after, 0, None

    def stage(self, message):
        pass

    def update(self, failed=False):
        self.done += 1
        if self.done == self.after:
            raise KeyboardInterrupt


def _rerun_counting(sw, out, monkeypatch):
    """Rerun ``sw`` into ``out``, recording the index of every run actually computed."""
    computed = []
    real = sweep.run_sweep_task

    def counting(run):
        computed.append(run.index)
        return real(run)

    monkeypatch.setattr(sweep, "run_sweep_task", counting)
    return computed, sweep.run_sweep(sw, out, figures=False)


def test_an_interrupted_sweep_rerun_computes_only_the_missing_runs(tmp_path, monkeypatch):
    sw = sweep.loads_sweep(random_sweep(10))
    with pytest.raises(KeyboardInterrupt):
        sweep.run_sweep(sw, tmp_path, progress=_Interrupt(4), figures=False)
    assert len(list((tmp_path / "runs").glob("*.json"))) == 4          # each run saved as it finished
    computed, table = _rerun_counting(sw, tmp_path, monkeypatch)
    assert sorted(computed) == list(range(4, 10))                       # only the six missing runs
    computed.clear()
    again = sweep.run_sweep(sw, tmp_path, figures=False)
    assert computed == [] and again.rows == table.rows                  # nothing left to run
    fresh = sweep.run_sweep(sw, None)                                   # uninterrupted, nothing saved
    assert fresh.rows == table.rows


def test_random_draws_are_seeded():
    a = sweep.loads_sweep(random_sweep(5, seed=2)).points()
    b = sweep.loads_sweep(random_sweep(5, seed=2)).points()
    c = sweep.loads_sweep(random_sweep(5, seed=3)).points()
    assert a == b and a != c
    th = np.array([p["initial.theta"] for p in a])
    assert th.shape == (5, 4, 3) and np.all(np.abs(th) <= 0.1)          # the paper's start is 0; spread 0.1


@pytest.mark.skipif(not native.available(), reason="threads share the cores on the compiled path only")
def test_threads_and_processes_give_the_serial_table():
    sw = sweep.loads_sweep(random_sweep(6))
    serial = sweep.run_sweep(sw)
    with ThreadPoolExecutor(2) as ex:
        threads = sweep.run_sweep(sw, executor=ex)
    with ProcessPoolExecutor(2) as ex:
        procs = sweep.run_sweep(sw, executor=ex)
    assert threads.rows == serial.rows and procs.rows == serial.rows     # exact: same code, same inputs
    assert len({r["tracking_error_max"] for r in serial.rows}) == 6      # and the runs differ


def _dask_equals_serial(runs):
    pytest.importorskip("dask.distributed")
    sw = sweep.loads_sweep(random_sweep(runs, seed=11))
    serial = sweep.run_sweep(sw)
    ex, close = sweep.make_executor(dask_local=2)         # a real LocalCluster: two worker processes
    try:
        first = sweep.run_sweep(sw, executor=ex)
        second = sweep.run_sweep(sw, executor=ex)         # pure=False: run again, not Dask's cached futures
    finally:
        close()
    assert first.rows == serial.rows and second.rows == serial.rows
    assert first.to_csv() == serial.to_csv()
    assert len(serial.rows) == runs and not serial.failed


def test_a_sweep_on_a_dask_local_cluster_returns_the_serial_table():
    _dask_equals_serial(8)


def test_a_64_run_sweep_on_a_dask_local_cluster_returns_the_serial_table():
    # default suite since the runs go to Dask in batches and the workers fork (8 s on the loaded machine)
    _dask_equals_serial(64)


def test_a_forked_local_cluster_starts_without_info_logging_and_restores_the_level():
    """Forked workers inherit locks held by the parent's threads: a worker forked while the parent's
    event loop wrote an INFO line once waited forever on its logging stream (executors' docstring).
    The cluster is started with the ``distributed`` loggers at WARNING, in the workers too."""
    import logging

    pytest.importorskip("dask.distributed")
    from symform.sweep import executors

    if not executors._forks():
        pytest.skip("process pools do not fork here: the workers are spawned")
    log = logging.getLogger("distributed")
    before = log.level
    log.setLevel(logging.INFO)
    try:
        ex, close = sweep.make_executor(dask_local=2)
        try:
            assert log.getEffectiveLevel() >= logging.WARNING
            levels = ex.client.run(lambda: {n: logging.getLogger(n).getEffectiveLevel()
                                            for n in ("distributed", "distributed.worker", "distributed.nanny")})
            assert len(levels) == 2
            for lv in levels.values():
                assert min(lv.values()) >= logging.WARNING, lv
        finally:
            close()
        assert log.level == logging.INFO, "expected the parent's level restored after the executor shut down"
    finally:
        log.setLevel(before)


def test_runs_go_to_dask_in_guided_batches_in_order():
    items = list(range(256))
    cut = sweep.batches(items, 2)
    assert [x for b in cut for x in b] == items                        # every run once, in order
    sizes = [len(b) for b in cut]
    assert max(sizes) == sweep.executors.MAX_BATCH and sizes == sorted(sizes, reverse=True)
    assert sizes[-1] == 1 and len(cut) < 256 // 4                      # single runs at the end, few tasks
    assert [len(b) for b in sweep.batches(list(range(5)), 4)] == [1] * 5
    with pytest.raises(ValueError, match="positive workers"):
        sweep.batches(items, 0)


def test_a_batch_saves_each_run_in_the_workers_folder(tmp_path):
    runs = sweep.loads_sweep(random_sweep(3)).runs()
    recs = sweep.run_sweep_batch(runs, str(tmp_path))
    assert [r["index"] for r in recs] == [0, 1, 2] and all(r["saved"] for r in recs)
    for r in recs:                                                      # the file holds the record
        saved = json.loads((tmp_path / f"{r['key']}.json").read_text())
        assert saved == {k: v for k, v in r.items() if k != "saved"}
    # a folder the worker does not see: the records come back unsaved, for the client to save
    recs = sweep.run_sweep_batch(runs[:1], str(tmp_path / "elsewhere"))
    assert "saved" not in recs[0] and not (tmp_path / "elsewhere").exists()


def test_an_interrupted_dask_sweep_keeps_what_finished_and_a_rerun_computes_only_the_rest(tmp_path, monkeypatch):
    pytest.importorskip("dask.distributed")
    sw = sweep.loads_sweep(random_sweep(40, seed=4))
    ex, close = sweep.make_executor(dask_local=2)
    try:
        with pytest.raises(KeyboardInterrupt):
            sweep.run_sweep(sw, tmp_path, executor=ex, progress=_Interrupt(3), figures=False)
    finally:
        close()                                     # the workers are gone: nothing more is written
    saved = {f.stem for f in (tmp_path / "runs").glob("*.json")}
    assert len(saved) >= 3                          # at least the runs the client was told of
    computed, table = _rerun_counting(sw, tmp_path, monkeypatch)
    assert sorted(computed) == [r.index for r in sw.runs() if r.key not in saved]
    monkeypatch.undo()
    assert table.rows == sweep.run_sweep(sw).rows   # the resumed table is the uninterrupted one


def test_a_failing_run_on_dask_is_a_row_with_its_error(tmp_path):
    pytest.importorskip("dask.distributed")
    text = FAILING_SWEEP
    sw = sweep.loads_sweep(text)
    ex, close = sweep.make_executor(dask_local=2)
    try:
        table = sweep.run_sweep(sw, tmp_path, executor=ex, figures=False)
    finally:
        close()
    assert table.column("status") == ["ok", "failed", "ok"]
    assert table.rows[1]["error"].startswith("IntegrationError") and "drone 1" in table.rows[1]["error"]
    assert table.rows == sweep.run_sweep(sw).rows                      # as the serial run has it


def test_symform_sweep_command_writes_the_table_and_resumes(tmp_path, capsys):
    cfg = tmp_path / "mc.toml"
    cfg.write_text(random_sweep(3))
    out = tmp_path / "out"
    assert main(["sweep", str(cfg), "--out", str(out), "--executor", "serial"]) == 0
    err = capsys.readouterr().err
    assert "3 runs (0 already saved), 3 to run" in err
    assert (out / "table.csv").read_text().count("\n") == 4
    assert main(["sweep", "--config", str(cfg), "--out", str(out), "--executor", "serial"]) == 0
    assert "3 runs (3 already saved), 0 to run" in capsys.readouterr().err
    assert main(["sweep", "--config", str(cfg), "--out", str(out), "--quiet", "--executor", "serial"]) == 0
    assert capsys.readouterr().err == ""
    assert main(["sweep", str(tmp_path / "missing.toml")]) == 2
    assert "expected an existing TOML file" in capsys.readouterr().err


def test_table_to_pandas_and_xarray():
    pd = pytest.importorskip("pandas")
    pytest.importorskip("xarray")
    table = sweep.run_sweep(sweep.loads_sweep(GRID))
    df = table.to_pandas()
    assert isinstance(df, pd.DataFrame) and list(df.columns) == list(table.columns) and len(df) == 6
    ds = table.to_xarray()
    assert dict(ds.sizes) == {"protocol": 1, "gains.k_theta": 2, "initial.theta[2][1]": 3}
    v = ds["tracking_error_max"].sel({"protocol": "COM", "gains.k_theta": 400.0, "initial.theta[2][1]": 0.1})
    assert float(v) == table.rows[5]["tracking_error_max"]


@pytest.mark.parametrize("name", ["gain_grid.toml", "monte_carlo.toml"])
def test_the_example_sweep_files_are_valid(name):
    from pathlib import Path

    sw = sweep.load_sweep(Path(__file__).resolve().parent.parent / "examples" / name)
    assert len(sw.runs()) == sw.n_points * len(sw.protocols) > 1


def test_axes_over_graph_families_faults_and_law_options():
    text = """
[sweep]
protocols = ["COM"]
metrics = ["tracking_error_max"]
[set.simulation]
horizon = 0.01
[[axis]]
field = "graph"
values = [{family = "chain", n = 3}, {family = "star", n = 5}]
[[axis]]
field = "faults"
name = "fault"
values = [[], [{kind = "delay", seconds = 0.001}]]
"""
    sw = sweep.loads_sweep(text)
    assert [sw.scenario_at(p).n for p in sw.points()] == [3, 3, 5, 5]      # N follows the graph
    assert [len(sw.scenario_at(p).faults) for p in sw.points()] == [0, 1, 0, 1]
    table = sweep.run_sweep(sw)
    assert not table.failed and table.columns[3:5] == ("graph", "fault")
    with pytest.raises(ScenarioError, match=r"axis\[1\]\.values = .*graph.family: expected one of chain, ring"):
        sweep.loads_sweep(text.replace('{family = "star", n = 5}', '{family = "bogus", n = 5}'))
    with pytest.raises(ScenarioError, match=r"law.omega_dot"):
        sweep.loads_sweep(text + '[[axis]]\nfield = "law.omega_dot"\nvalues = ["exact", "sideways"]\n')


def test_symform_sweep_on_a_running_dask_scheduler_leaves_the_cluster_up(tmp_path, capsys):
    """``--dask ADDRESS``: the command's batches run on a scheduler it does not own, and it closes only its client."""
    pytest.importorskip("dask.distributed")
    cfg = tmp_path / "mc.toml"
    cfg.write_text(random_sweep(12, seed=8))
    ex, close = sweep.make_executor(dask_local=2)
    try:
        address = ex.cluster.scheduler_address
        assert main(["sweep", str(cfg), "--out", str(tmp_path / "out"), "--dask", address, "--quiet",
                     "--no-figures"]) == 0
        assert ex.client.run(lambda: 1) and len(ex.client.nthreads()) == 2      # the cluster is still up
        table = sweep.SweepTable.from_json((tmp_path / "out" / "table.json").read_text())
        assert table.rows == sweep.run_sweep(sweep.load_sweep(cfg)).rows     # the serial table
        assert len(list((tmp_path / "out" / "runs").glob("*.json"))) == 12  # every run saved
    finally:
        close()
