"""The full bench's large-team figures: a child process per run, RTF and peak RSS (VmHWM)."""

from swarm_agent.bench import suite as bench


def test_large_runs_report_rtf_peak_rss_and_scaling(monkeypatch):
    # A small stand-in for the 10,000-robot case (same code path: a child process streaming
    # into the columnar log); the real sizes run in `swarm bench` without --quick only.
    monkeypatch.setattr(bench, "_LARGE_CASES", ((10000 // 25, None, ("0",)),))
    monkeypatch.setattr(bench, "_SIM_CASES", {**bench._SIM_CASES,
                                              False: ((21, 1.0, 1), (100, 1.0, 1), (40, 0.5, 1))})
    res = bench._sim_large(0.25, {"sim_wall_s_40": [0.1]})
    assert res["sim_duration_s_400"] == [0.25]
    assert res["sim_rtf_400"][0] > 0.0
    assert 30.0 < res["sim_peak_rss_mb_400"][0] < 4000.0  # a Python with numpy and scipy
    assert res["sim_robot_steps_per_s_400"][0] == 400 * 6 / res["sim_wall_s_400"][0]


def test_the_guard_reads_the_new_keys_the_right_way_round():
    ref = {"sim_rtf_10000": 1.0, "sim_scaling_10000_over_1000": 10.0,
           "sim_peak_rss_mb_10000": 1000.0}
    ok = {"sim_rtf_10000": 0.5, "sim_scaling_10000_over_1000": 25.0,
          "sim_peak_rss_mb_10000": 2500.0}
    assert bench.check(ok, ref) == []
    bad = {"sim_rtf_10000": 0.3, "sim_scaling_10000_over_1000": 31.0,
           "sim_peak_rss_mb_10000": 3100.0}
    assert len(bench.check(bad, ref)) == 3
