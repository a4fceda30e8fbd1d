"""Fault tolerance on real processes and a real router: robots die, freeze, rejoin.

The tests on ``recorded_team`` run in both profiles: ``[open]``, and ``[secure]`` (slow), a
secure router of the team (mutual TLS, the team's access control) with a certificate per
process, so that a feature the access control misses fails here (issue 30: the roster).

Measured figures are printed and appended to ``$FAULT_FIGURES`` (JSON lines) when that
variable is set, which is how docs/reliability.md was filled.
"""

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from faultkit import STARTUP_S, Recorder, Team, position_errors, write_figures
from prockit import wait_until

from swarm_agent.bus import keys
from swarm_agent.bus.session import LivelinessWatch, free_tcp_port, open_client
from world_sim.rundir import LOG_COLUMNS

pytestmark = pytest.mark.zenoh


def _figures(name, **values):
    test = os.environ.get("PYTEST_CURRENT_TEST", "").split(" ")[0]  # with its [open]/[secure]
    print(f"FIGURES {name} ({test}): {values}")
    dest = os.environ.get("FAULT_FIGURES")
    if dest:
        write_figures(Path(dest), {"fault": name, "test": test, **values})


@pytest.fixture
def recorders():
    made = []
    yield made
    for r in made:
        r.close()


@pytest.fixture(params=["open", pytest.param("secure", marks=pytest.mark.slow)])
def profile(request):
    """``open`` (the default profile) or ``secure`` (a secure router per team)."""
    return request.param


@pytest.fixture
def secure_routers():
    """Secure routers a test opens; closed after its teams and recorders (set up first)."""
    with contextlib.ExitStack() as stack:
        yield stack


@pytest.fixture
def recorded_team(secure_routers, profile, router, watch, tmp_path, teams, recorders):
    """``start(name, n, mode=...)``: an S2 team on ``router``, started, with its Recorder.

    Both are torn down after the test (the ``teams`` and ``recorders`` fixtures). Under the
    ``secure`` profile the team runs on a secure router of its own (its CA, its access
    control), its processes each with their own certificate; the recorder and the watch
    are on that router's own session, which the access control does not see.
    """

    def start(name, n, *, mode):
        endpoint, session, w, certs = router.endpoint, router.session, watch, None
        if profile == "secure":
            from swarm_agent.bus.security import TlsFiles, secure_router
            from swarm_agent.deploy.certs import make_team_certs

            certs = tmp_path / f"certs-{name}"
            make_team_certs(certs, team=name, robots=n)
            r = secure_routers.enter_context(secure_router(
                TlsFiles.in_dir(certs, f"router.{name}"), team=name, robots=n,
                operator_listener=False))
            w = secure_routers.enter_context(LivelinessWatch(r.session, "swarm/**"))
            endpoint, session = r.endpoint, r.session
        team = Team(endpoint, tmp_path, team=name, scenario="S2", robots=n, mode=mode,
                    certs=certs)
        teams.append(team)
        rec = Recorder(session, name)
        recorders.append(rec)
        team.start(w)
        return team, rec

    return start


def _wait_team_time(rec, t, *, timeout=180.0):
    wait_until(lambda: rec.team_time() >= t, timeout=timeout, what=f"team time {t} s")


def _wait_live(rec, since, live, *, timeout=30.0):
    def seen():
        return next((t for t, got in rec.live_at(since) if got == tuple(live)), None)
    wait_until(lambda: seen() is not None, timeout=timeout, what=f"a roster with live={live}")
    return seen()


def _wait_links(rec, rid, prev, nxt, since, *, timeout=30.0):
    def ok():
        c = rec.last_counters(rid, since)
        return c is not None and (c["prev_id"], c["next_id"]) == (prev, nxt)
    wait_until(ok, timeout=timeout, what=f"agent {rid} linked to ({prev}, {nxt})")
    return time.monotonic()


def _recovery_s(t, err, t_from, tol):
    """Team time from ``t_from`` until the max error of the given robots stays below ``tol``."""
    after = t >= t_from
    bad = np.nonzero(after & (err.max(axis=1) >= tol))[0]
    if bad.size == 0:
        return 0.0
    last = bad[-1] + 1
    return float(t[last] - t_from) if last < len(t) else float("inf")


@pytest.mark.slow
@pytest.mark.parametrize("policy", ["respace", "hold"])
def test_sigkill_agent_relinks_respaces_and_rejoins(tmp_path, policy, recorded_team):
    n, victim, name = 5, 2, f"kill-{policy}"
    team, rec = recorded_team(name, n, mode="realtime")
    out = tmp_path / "run"
    proc = team.start_world(out, duration=60.0, extra=["--roster-policy", policy])
    _wait_team_time(rec, 8.0)
    os.kill(team.group.children[f"agent-{victim}"].pid, signal.SIGKILL)
    killed = time.monotonic()
    seen = _wait_live(rec, killed, [0, 1, 3, 4])
    linked = max(_wait_links(rec, 1, 0, 3, killed), _wait_links(rec, 3, 1, 4, killed))
    k_dead = next(m.k for t, m in rec.rosters if t >= killed and victim not in m.roster.live)
    _wait_team_time(rec, 35.0)
    team.start_agent(victim, name=f"agent-{victim}-again")
    restarted = time.monotonic()
    back = _wait_live(rec, restarted, range(n), timeout=STARTUP_S)
    _wait_links(rec, 1, 0, 2, restarted)
    _wait_links(rec, 3, 2, 4, restarted)
    k_back = next(m.k for t, m in rec.rosters if t >= restarted and victim in m.roster.live)
    summary, logs = team.finish_world(proc, out, timeout=240)
    t = logs[0]["t"]
    lost_rows = round(60.0 / 0.1) + 1 - min(len(g["t"]) for g in logs)
    assert lost_rows == 0  # every robot's log is complete, the dead one's too
    d = summary["distributed"]
    assert d["roster_policy"] == policy
    assert [e["live"] for e in d["roster_events"]] == [[0, 1, 3, 4], list(range(n))]
    # The dead robot's backend got zero wheels from the tick its token vanished until it rejoined.
    dead = slice(k_dead, k_back)
    assert np.all(logs[victim]["vL"][dead] == 0.0)
    assert np.all(logs[victim]["vR"][dead] == 0.0)
    survivors = [0, 1, 3, 4]
    err4 = position_errors(logs, survivors)
    err5 = position_errors(logs)
    t_dead, t_back = t[k_dead], t[k_back]
    # The survivors' slots moved (respace) or stayed (hold); either way they converge again.
    phi_span = {"respace": [0.0, 0.5 * np.pi, np.pi, 1.5 * np.pi],
                "hold": [2 * np.pi * i / n for i in survivors]}[policy]
    before_back = k_back - 5
    for j, i in enumerate(survivors):
        ang = np.arctan2(logs[i]["y_d"][before_back] / 10.0, logs[i]["x_d"][before_back] / 8.0)
        assert ang % (2 * np.pi) == pytest.approx(phi_span[j], abs=0.35), (i, ang)
    assert err4[before_back].max() < 0.3
    assert err5[-1].max() < 0.3
    rec_dead = _recovery_s(t[:before_back], err4[:before_back], t_dead, 0.3)
    rec_back = _recovery_s(t, err5, t_back, 0.3)
    assert rec_dead < 30.0
    assert rec_back < 30.0
    _figures(f"sigkill agent ({policy})", detection_s=round(seen - killed, 3),
             relink_s=round(linked - killed, 3), rejoin_detect_s=round(back - restarted, 3),
             recovery_after_death_s=rec_dead, recovery_after_rejoin_s=rec_back,
             final_max_error_m=float(err5[-1].max()), abs_error_mm=summary["table1"]["abs_error_mm"],
             log_rows_lost=lost_rows)




@pytest.mark.slow
def test_sigstop_agent_is_detected_gone_then_back(tmp_path, recorded_team):
    n, victim, name = 4, 1, "freeze"
    team, rec = recorded_team(name, n, mode="realtime")
    out = tmp_path / "run"
    proc = team.start_world(out, duration=40.0)
    _wait_team_time(rec, 5.0)
    pid = team.group.children[f"agent-{victim}"].pid
    os.kill(pid, signal.SIGSTOP)
    frozen = time.monotonic()
    try:
        gone = _wait_live(rec, frozen, [0, 2, 3])
        _wait_links(rec, 0, 3, 2, frozen)
        _wait_team_time(rec, rec.team_time() + 3.0)
    finally:
        os.kill(pid, signal.SIGCONT)
    resumed = time.monotonic()
    back = _wait_live(rec, resumed, range(n))
    _wait_links(rec, 0, 3, 1, resumed)
    summary, logs = team.finish_world(proc, out, timeout=240)
    assert [e["live"] for e in summary["distributed"]["roster_events"]] == [[0, 2, 3], [0, 1, 2, 3]]
    err = position_errors(logs)
    assert err[-1].max() < 0.3
    assert 0.3 < gone - frozen < 5.0  # the 1 s lease, not the 10 s default
    _figures("sigstop/sigcont agent", detection_s=round(gone - frozen, 3),
             back_s=round(back - resumed, 3), final_max_error_m=float(err[-1].max()))


# ------------------------------------------------------------------------- router restart


class StandaloneRouter:
    """``python -m swarm_agent.router_cmd`` on a fixed loopback port, restartable."""

    def __init__(self, endpoint, log):
        self.endpoint, self.log, self.proc = endpoint, log, None

    def start(self):
        with self.log.open("ab") as err:
            self.proc = subprocess.Popen([sys.executable, "-m", "swarm_agent.router_cmd",
                                          "--listen", self.endpoint], stdout=subprocess.PIPE,
                                         stderr=err, text=True)
        line = self.proc.stdout.readline()  # "router ready on ..." once it listens
        assert "router ready" in line, line

    def kill(self):
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
        if self.proc is not None:
            self.proc.wait()
            self.proc.stdout.close()


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["realtime", "lockstep"])
def test_router_restart_mid_run_everyone_reconnects(tmp_path, teams, recorders, mode):
    n, name = 4, f"reroute-{mode}"
    router = StandaloneRouter(f"tcp/127.0.0.1:{free_tcp_port()}", tmp_path / "router.log")
    router.start()
    try:
        with open_client(router.endpoint) as session:
            team = Team(router.endpoint, tmp_path, team=name, scenario="S2", robots=n,
                        mode=mode)
            teams.append(team)
            rec = Recorder(session, name)
            recorders.append(rec)
            with LivelinessWatch(session, "swarm/**") as watch:
                team.start(watch)
                out = tmp_path / "run"
                proc = team.start_world(out, duration=40.0)
                _wait_team_time(rec, 8.0)
                router.kill()
                down = time.monotonic()
                wait_until(lambda: not watch.alive(), timeout=10, what="the tokens to vanish")
                time.sleep(2.0)  # the outage itself: the router stays down for 2 s
                router.start()
                restarted = time.monotonic()
                want = {keys.alive_key(name, "agent", i) for i in range(n)}
                wait_until(lambda: want <= watch.alive(), timeout=60,
                           what="every agent back on the restarted router")
                back = time.monotonic()
                t_back = rec.team_time()
                wait_until(lambda: rec.team_time() > t_back + 1.0, timeout=60,
                           what="ticks after the restart")
                ticks_back = time.monotonic()
                summary, logs = team.finish_world(proc, out, timeout=240)
        assert team.group.exited() == {"world": 0}  # nobody else died of the outage
    finally:
        router.kill()
    lost_rows = round(40.0 / 0.1) + 1 - min(len(g["t"]) for g in logs)
    assert lost_rows == 0
    gaps = summary["distributed"]["router_gaps"]
    assert len(gaps) == 1, gaps
    assert 1.5 < gaps[0]["wall_s"] < 30.0
    if mode == "realtime":  # the world's clock runs on; the robots stood still meanwhile
        assert 8.0 <= gaps[0]["t_s"] < gaps[0]["until_t_s"] < 40.0
    else:  # lockstep holds the clock while nobody can answer (within a tick or two)
        assert 8.0 <= gaps[0]["t_s"] <= gaps[0]["until_t_s"] <= gaps[0]["t_s"] + 0.25
        assert summary["distributed"]["paused_s"] > 1.0
    err = position_errors(logs)
    assert err[-1].max() < 0.3
    _figures(f"router restart (2 s outage, {mode})", outage_s=round(restarted - down, 3),
             reconnect_after_restart_s=round(back - restarted, 3),
             ticks_after_restart_s=round(ticks_back - restarted, 3),
             gap_in_summary_s=round(gaps[0]["wall_s"], 3), log_rows_lost=lost_rows,
             final_max_error_m=float(err[-1].max()))


# ------------------------------------------------------------------------- shape server, world-sim


@pytest.mark.slow
def test_shape_server_then_world_sim_die(tmp_path, recorded_team):
    n, name = 3, "orphans"
    team, rec = recorded_team(name, n, mode="realtime")
    proc = team.start_world(tmp_path / "run", duration=600.0)
    _wait_team_time(rec, 3.0)
    team.group.children["shape"].kill()
    shape_killed = time.monotonic()

    def stale_everywhere():
        got = [rec.last_counters(i, shape_killed) for i in range(n)]
        return all(c is not None and c["shape_stale"] == 1 for c in got)

    wait_until(stale_everywhere, timeout=30, what="every agent to report a stale shape")
    stale_seen = time.monotonic()
    wait_until(lambda: sum(t > stale_seen for t, _ in rec.cmds) >= 10 * n, timeout=30,
               what="commands on the last shape")
    assert all(np.isfinite(c.wheels).all() for _, c in rec.cmds)
    assert all(c.diag is not None for t, c in rec.cmds if t > stale_seen)  # still controlling
    # World-sim dies (SIGKILL, the writer of the robot logs): the agents see their own state
    # go stale and command zero; the logs stay parseable and lose at most the last second.
    proc.kill()
    proc.wait()
    world_killed = time.monotonic()
    with rec.lock:
        k_last = max(m.k for _, m in rec.ticks)  # the last tick published before death
    rows = []
    for i in range(n):
        path = tmp_path / "run" / f"robot_{i:02d}.csv"
        header = path.read_text().splitlines()[0].split(",")
        assert tuple(header) == LOG_COLUMNS
        data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
        assert data.shape[1] == len(LOG_COLUMNS)
        assert np.allclose(data[:, 0], np.arange(len(data)) * 0.1)  # whole rows, in order
        rows.append(len(data))
    assert not (tmp_path / "run" / "summary.json").exists()
    lost = k_last + 1 - min(rows)
    assert 0 <= lost <= 1.0 / 0.1 + 2  # at most the last second (plus the tick in flight)
    wait_until(lambda: any(t > world_killed and c.wheels == (0.0, 0.0) for t, c in rec.cmds),
               timeout=30, what="a stop command after the world-sim died")
    first_zero = min(t for t, c in rec.cmds if t > world_killed and c.wheels == (0.0, 0.0))
    settle = first_zero + 1.0  # every agent's own state is stale by then
    wait_until(lambda: sum(t > settle for t, _ in rec.cmds) >= 10 * n, timeout=30,
               what="a second of commands after the world-sim died")
    late = [c for t, c in rec.cmds if t > settle]
    assert late, "agents went silent instead of commanding stops"
    assert all(c.wheels == (0.0, 0.0) for c in late)
    assert set(team.group.exited()) == {"world", "shape"}  # the agents survived both
    _figures("shape server dies", stale_reported_s=round(stale_seen - shape_killed, 3),
             shape_stale_s_setting=3.0)
    _figures("world-sim dies", first_stop_s=round(first_zero - world_killed, 3),
             log_rows_lost=lost, log_rows_written=min(rows), log_seconds_lost=lost * 0.1,
             nonzero_after_settle=sum(c.wheels != (0.0, 0.0) for c in late))


# ------------------------------------------------------------------------- lossy, slow links

LOSSY = "*:drop=0.2,delay_ms=100,jitter_ms=50,seed=11"


@pytest.mark.slow
def test_s2_converges_with_20_percent_loss_and_100ms_jittered_delay(router, watch, tmp_path,
                                                                    teams):
    n, duration = 5, 90.0
    clean = Team(router.endpoint, tmp_path, team="clean", scenario="S2", robots=n, mode="realtime")
    lossy = Team(router.endpoint, tmp_path, team="lossy", scenario="S2", robots=n,
                 agent_args=["--faults", LOSSY], mode="realtime")
    teams += [clean, lossy]
    clean.start(watch)
    lossy.start(watch)
    pc = clean.start_world(tmp_path / "clean-run", duration=duration)
    pl = lossy.start_world(tmp_path / "lossy-run", duration=duration,
                           extra=["--faults", LOSSY.replace("*", "cmd")])
    sc, lc = clean.finish_world(pc, tmp_path / "clean-run", timeout=400)
    sl, ll = lossy.finish_world(pl, tmp_path / "lossy-run", timeout=400)
    ec, el = position_errors(lc), position_errors(ll)
    assert el[-1].max() < 0.3  # converged despite the faults
    d = sl["distributed"]
    health = d["agent_health"]
    dropped = sum(h["counters"]["fault_dropped"] for h in health.values())
    passed = sum(h["counters"]["fault_passed"] for h in health.values())
    assert 0.17 < dropped / (dropped + passed) < 0.23  # the injector did drop 20 %
    assert "fault_dropped" not in sc["distributed"]["agent_health"]["0"]["counters"]
    # Reordering is reported, not required: at 10 Hz (100 ms apart) a 100 +- 50 ms delay
    # can swap two messages only at the extremes of the jitter.
    abs_c, abs_l = sc["table1"]["abs_error_mm"], sl["table1"]["abs_error_mm"]
    assert abs_l < 5.0 * abs_c + 50.0
    _figures("20 % loss, 100 +- 50 ms delay (S2, 5 robots, 90 s, real time)",
             abs_error_mm_clean=abs_c, abs_error_mm_lossy=abs_l,
             final_max_error_m_clean=float(ec[-1].max()),
             final_max_error_m_lossy=float(el[-1].max()),
             stale_commands_lossy=d["stale_commands"],
             injected_drop_fraction=dropped / (dropped + passed),
             reordered=sum(h["counters"]["reordered"] for h in health.values()),
             lagging=sum(h["counters"]["lagging_prev"] + h["counters"]["lagging_next"]
                         for h in health.values()),
             stale=sum(h["counters"]["stale_prev"] + h["counters"]["stale_next"]
                       for h in health.values()))


# ------------------------------------------------------------------------- lockstep


def test_lockstep_run_survives_a_sigkilled_agent(tmp_path, recorded_team):
    n, victim, name = 4, 2, "lockkill"
    team, rec = recorded_team(name, n, mode="lockstep")
    out = tmp_path / "run"
    proc = team.start_world(out, duration=40.0)
    _wait_team_time(rec, 3.0)
    os.kill(team.group.children[f"agent-{victim}"].pid, signal.SIGKILL)
    summary, logs = team.finish_world(proc, out, timeout=240)
    d = summary["distributed"]
    events = d["roster_events"]
    assert [e["live"] for e in events] == [[0, 1, 3]]
    assert d["deadline_misses"] == 0  # the world never waited for the dead agent's deadline
    k_dead = events[0]["k"]
    assert np.all(logs[victim]["vL"][k_dead:] == 0.0)
    assert np.all(logs[victim]["vR"][k_dead:] == 0.0)
    err = position_errors(logs, [0, 1, 3])
    assert err[-1].max() < 0.3  # the three survivors re-spaced and converged
    _figures("sigkill agent (lockstep, respace)", k_dead=k_dead, resends=d["resends"],
             final_max_error_m=float(err[-1].max()), deadline_misses=d["deadline_misses"])
