from tennislab.imitation.bench import ImitateBenchArgs, measure


def test_bench_reports_end_to_end_beside_sim_only(capsys, sway_clips):
    summary = measure(ImitateBenchArgs(num_envs=(4,), iterations=1, horizon=2, hidden_dims=(16,), nthread=1), sway_clips[0])
    (row,) = summary["results"]
    assert row["samples"] == 4 * 2
    assert 0 < row["end_to_end_samples_per_s"] < row["sim_only_samples_per_s"]
    assert abs(row["ratio"] - row["end_to_end_samples_per_s"] / row["sim_only_samples_per_s"]) < 1e-9
    assert abs(row["ratio"] + row["share_env_and_policy"] + row["share_update"] - 1.0) < 1e-9
    assert "end-to-end" in capsys.readouterr().out
