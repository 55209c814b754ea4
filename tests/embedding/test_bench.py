from tennislab.embedding.bench import BenchArgs, run


def test_bench_reports_frames_per_second(capsys):
    result = run(BenchArgs(batch=32, steps=2, rounds=1, json=True))
    rows = result["results"]
    assert len(rows) == 4 and all(r["frames_per_s"] > 0 for r in rows)
    assert '"benchmark"' in capsys.readouterr().out
