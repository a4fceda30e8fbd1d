"""``swarm sweep``: specs, a LocalCluster, a real dask scheduler with two worker processes."""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from prockit import stop_group

from swarm_agent.core import TABLE1_KEYS, RobotParams, get_scenario
from swarm_agent.rulebase_io import load_rulebase
from world_sim.engine import simulate
from world_sim.summary import summarize
from world_sim.sweep import load_results, load_spec, parse_spec, run_sweep

distributed = pytest.importorskip("distributed")

BIN = Path(sys.executable).parent
SPEC = """
scenarios = ["S2"]
seeds = [0, 1]
robots = [4]
duration = 1.0
[params.default]
[params.fixed]
gains = "fixed"
"""


def _swarm(*args, timeout=240):
    return subprocess.run([str(BIN / "swarm"), *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, check=False)


@pytest.fixture
def spec_file(tmp_path):
    path = tmp_path / "grid.toml"
    path.write_text(SPEC)
    return path


def test_spec_spans_the_product_of_its_axes():
    spec = parse_spec({"scenarios": ["S1", "S2"], "seeds": {"start": 3, "count": 4},
                       "robots": [3, 5], "duration": 2,
                       "params": {"a": {}, "b": {"detour_clearance": 0}}})
    assert len(spec.cells) == 2 * 4 * 2 * 2
    assert {c.seed for c in spec.cells} == {3, 4, 5, 6}
    assert len({c.key for c in spec.cells}) == len(spec.cells)
    b = next(c for c in spec.cells if c.variant == "b")
    assert b.controller_params().detour_clearance == 0.0
    # the hash follows the resolved settings, not the label
    same = parse_spec({"scenarios": ["S1"], "seeds": [3], "robots": [3], "duration": 2,
                       "params": {"renamed": {"detour_clearance": 0.0}}})
    assert same.cells[0].key == next(c.key for c in spec.cells if c.variant == "b"
                                     and c.scenario == "S1" and c.seed == 3 and c.robots == 3)
    other = parse_spec({"scenarios": ["S1"], "seeds": [3], "robots": [3], "duration": 3,
                        "params": {"renamed": {"detour_clearance": 0.0}}})
    assert other.cells[0].key != same.cells[0].key


@pytest.mark.parametrize(("data", "words"), [
    ({"scenarios": ["S9"], "seeds": 2}, "unknown scenario"),
    ({"scenarios": ["S1"], "seeds": 0}, "seeds"),
    ({"scenarios": ["S1"], "seeds": [1, 1]}, "repeats"),
    ({"scenarios": ["S1"], "seeds": 2, "colour": 1}, "unknown key"),
    ({"scenarios": ["S1"], "seeds": 2, "params": {"x": {"no_such": 1}}}, "unknown controller setting"),
    ({"scenarios": ["S1"], "seeds": 2, "params": {"x": {"gain_bound": 3}}}, "true or false"),
    ({"scenarios": ["S1"], "seeds": 2, "params": {"x": {"collision_gain": -1}}}, "params.x"),
    ({"scenarios": ["S1"], "seeds": 2, "controllers": ["nope"]}, "not a controller"),
    ({"scenarios": ["S1"], "seeds": 2, "dt": float("nan")}, "dt"),
    ({"scenarios": ["S1"], "seeds": 2, "params": {"a": {}, "b": {}}}, "same settings"),
])
def test_bad_specs_are_rejected_with_the_key_named(data, words):
    with pytest.raises(ValueError, match=words):
        parse_spec(data)


def test_cli_rejects_a_bad_spec_in_one_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("scenarios: [S1]\nseeds: -3\n")
    done = _swarm("sweep", bad, "--out", tmp_path / "o")
    assert done.returncode == 2
    assert "Traceback" not in done.stderr
    assert done.stderr.strip().count("\n") == 0
    assert "seeds" in done.stderr
    done = _swarm("sweep", bad.with_suffix(".toml"))
    assert done.returncode == 2
    assert "cannot read" in done.stderr
    good = tmp_path / "ok.toml"
    good.write_text(SPEC)
    done = _swarm("sweep", good, "--scheduler", "localhost:1")
    assert done.returncode == 2
    assert "tcp://" in done.stderr


def _expected_row(cell):
    """The same cell through simulate and summarize, in this process (as swarm sim does)."""
    sc = get_scenario(cell.scenario)
    p = cell.controller_params()
    log = simulate(sc, robots=cell.robots, duration=cell.duration, dt=cell.dt, seed=cell.seed,
                   params=p, robot=RobotParams(), rulebase=load_rulebase() if p.gains == "fuzzy"
                   else None)
    return summarize(log, scenario=sc, robots=cell.robots, duration=cell.duration, dt=cell.dt,
                     seed=cell.seed, params=p, robot=RobotParams())


def test_local_cluster_sweep_records_every_cell_and_resumes(spec_file, tmp_path):
    out = tmp_path / "sweep"
    done = _swarm("sweep", spec_file, "--out", out, "--workers", 2, "--quiet")
    assert done.returncode == 0, done.stderr
    assert "4 run now (0 failed), 0 finished before" in done.stdout
    rows = load_results(out)
    spec = load_spec(spec_file)
    assert [r["key"] for r in rows] == [c.key for c in spec.cells]
    assert all(r["status"] == "ok" for r in rows)
    assert (out / "results.parquet").is_file()
    for name in ("abs_error_mm", "saturation_events", "min_separation_m"):
        assert (out / f"box_{name}.png").stat().st_size > 1000
    # each row is exactly the in-process run's Table 1 (same code, same floats)
    for cell, row in zip(spec.cells, rows, strict=True):
        want = _expected_row(cell)
        assert {k: row[k] for k in TABLE1_KEYS} == pytest.approx(want["table1"], rel=0, abs=0)
        assert row["saturation_events"] == want["saturation_events"]
    # the parquet table holds the same rows
    import pyarrow.parquet as pq

    table = pq.read_table(out / "results.parquet").to_pylist()
    assert [t["abs_error_mm"] for t in table] == [r["abs_error_mm"] for r in rows]
    # resume: nothing runs again; a deleted cell record is the only one re-run
    again = _swarm("sweep", spec_file, "--out", out, "--workers", 1, "--quiet")
    assert again.returncode == 0, again.stderr
    assert "0 run now (0 failed), 4 finished before" in again.stdout
    (out / "cells" / f"{spec.cells[2].key}.json").unlink()
    again = _swarm("sweep", spec_file, "--out", out, "--workers", 1, "--quiet")
    assert "1 run now (0 failed), 3 finished before" in again.stdout
    def strip(rs):
        return [{k: v for k, v in r.items() if k not in ("wall_s", "worker")} for r in rs]

    assert strip(load_results(out)) == strip(rows)  # the re-run cell gave the same figures


def test_a_failed_cell_is_recorded_and_the_sweep_goes_on(tmp_path, monkeypatch):
    # Threads in this process (processes=False), so that the patched engine is the one run.
    from distributed import LocalCluster

    import world_sim.engine as engine

    real = engine.simulate

    def flaky(scenario, **kw):
        if kw["seed"] == 1:
            raise FloatingPointError("injected failure of seed 1")
        return real(scenario, **kw)

    monkeypatch.setattr(engine, "simulate", flaky)
    spec = parse_spec({"scenarios": ["S2"], "seeds": [0, 1, 2], "robots": [3], "duration": 0.5})
    with LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                      dashboard_address=":0") as cluster:
        report = run_sweep(spec, tmp_path / "s", scheduler=cluster.scheduler_address, plots=False)
    assert (report.ran, report.failed, report.skipped) == (3, 1, 0)
    rows = load_results(tmp_path / "s")
    assert [r["status"] for r in rows] == ["ok", "failed", "ok"]
    assert "FloatingPointError: injected failure of seed 1" in rows[1]["error"]
    assert rows[1]["abs_error_mm"] is None
    assert rows[0]["abs_error_mm"] is not None
    # on the next run, the failed cell (only) is tried again
    monkeypatch.setattr(engine, "simulate", real)
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                      dashboard_address=":0") as cluster:
        report = run_sweep(spec, tmp_path / "s", scheduler=cluster.scheduler_address, plots=False)
    assert (report.ran, report.failed, report.skipped) == (1, 0, 2)
    assert [r["status"] for r in load_results(tmp_path / "s")] == ["ok"] * 3


def _stop(procs):
    for p in procs:
        stop_group(p, grace=20.0)


def test_sweep_on_a_dask_scheduler_and_two_worker_processes(spec_file, tmp_path):
    sched_file = tmp_path / "scheduler.json"
    procs = []
    logs = [open(tmp_path / f"{name}.log", "w") for name in ("scheduler", "w1", "w2")]  # noqa: SIM115
    try:
        procs.append(subprocess.Popen(
            [str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", "0",
             "--no-dashboard", "--scheduler-file", str(sched_file)],
            stdout=logs[0], stderr=subprocess.STDOUT, start_new_session=True))
        deadline = time.monotonic() + 60
        while not sched_file.exists():  # readiness: the scheduler writes its address file
            assert procs[0].poll() is None, (tmp_path / "scheduler.log").read_text()
            assert time.monotonic() < deadline, "the dask scheduler did not start in 60 s"
            time.sleep(0.1)
        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        for log in logs[1:]:
            procs.append(subprocess.Popen(
                [str(BIN / "dask"), "worker", address, "--nthreads", "1", "--nworkers", "1",
                 "--host", "127.0.0.1", "--no-dashboard"],
                stdout=log, stderr=subprocess.STDOUT, start_new_session=True))
        from distributed import Client

        with Client(address, timeout="30s") as client:  # readiness: both workers registered
            client.wait_for_workers(2, timeout=90)
            pids = set(client.run(os.getpid).values())
        assert len(pids) == 2
        assert os.getpid() not in pids
        out = tmp_path / "sweep"
        done = _swarm("sweep", spec_file, "--out", out, "--scheduler", address, "--quiet")
        assert done.returncode == 0, done.stderr
        rows = load_results(out)
        assert len(rows) == 4
        assert all(r["status"] == "ok" for r in rows)
        ran_on = {int(r["worker"].rsplit(":", 1)[1]) for r in rows}
        assert ran_on <= pids  # computed on the external worker processes
        for cell, row in zip(load_spec(spec_file).cells, rows, strict=True):
            assert row["abs_error_mm"] == _expected_row(cell)["table1"]["abs_error_mm"]
    finally:
        _stop(procs)
        for log in logs:
            log.close()
    assert all(p.poll() is not None for p in procs)
