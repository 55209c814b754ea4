import json

import pytest

from tennislab.sim.bench import SimBenchArgs, StabilityArgs, run, stability


def test_bench_sim_reports_rates_and_ratios(tmp_path, capsys):
    out = tmp_path / "sim.json"
    summary = run(SimBenchArgs(worlds=(2,), physics_hz=(120,), control_steps=2, rounds=1, nthread=1, json=True, out=out))
    printed = json.loads(capsys.readouterr().out)
    assert printed["results"] == json.loads(out.read_text())["results"] == summary["results"]
    assert [(r["actions"], r["worlds"], r["physics_hz"]) for r in summary["results"]] == [("zero", 2, 120), ("random", 2, 120)]
    for row in summary["results"]:
        assert row["samples_per_s"] > 0 and row["raw_samples_per_s"] > 0
        assert row["ratio"] == pytest.approx(row["samples_per_s"] / row["raw_samples_per_s"])


def test_stability_counts_episodes(capsys):
    summary = stability(StabilityArgs(episodes=3, worlds=2, episode_s=0.5, nthread=1))
    assert summary["episodes"] == 4 and summary["physics_steps"] == 4 * 15 * 4
    assert summary["unstable_worlds"] == 0 and summary["passed"]


@pytest.mark.slow
def test_no_unstable_world_in_1000_ten_second_random_target_episodes():
    summary = stability(StabilityArgs())
    assert summary["episodes"] == 1000 and summary["unstable_worlds"] == 0
