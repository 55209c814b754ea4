"""Session, rally and motion-quality statistics against hand-counted answers."""

import json

import numpy as np
import pytest

from tennislab.errors import UserError
from tennislab.eval.metrics import motion_quality, rally_lengths, session_rates, summarize_rallies, summarize_sessions, write_report
from tennislab.eval.record import MatchRecord, PlayerInfo
from tennislab.humanoid.skeleton import NUM_JOINTS, rest_positions

from .conftest import shot_table


def _session(index: int, balls: int, hits: int, ins: int, errors=None) -> dict:
    """Columns of one session: the first `hits` balls hit, the first `ins` of them in."""
    hit = np.arange(balls) < hits
    bounce_in = np.arange(balls) < ins
    error = np.full(balls, np.nan)
    error[:ins] = 1.0 if errors is None else errors
    return {"session": np.full(balls, index), "hit": hit, "bounce_in": bounce_in, "bounce_error": error,
            "launch_frame": np.arange(balls) * 60, "stroke": np.where(hit, "forehand", "")}


def _table(*sessions: dict):
    return shot_table(**{k: np.concatenate([s[k] for s in sessions]) for k in sessions[0]})


def test_one_session_rates():
    errors = np.array([1.0, 2.0, 3.0, 0.5, 0.5, 1.0, 2.0, 1.0, 2.0])
    rates = session_rates(_table(_session(7, balls=15, hits=12, ins=9, errors=errors)))
    assert rates.session.tolist() == [7] and rates.balls.tolist() == [15]
    assert rates.hit_rate[0] == pytest.approx(0.8) and rates.bounce_in_rate[0] == pytest.approx(0.6)
    assert rates.bounce_error_m[0] == pytest.approx(errors.mean())


def test_quantiles_over_sessions_and_sessions_without_in_bounce():
    # Hit rates 0/4 .. 4/4 over five sessions of four balls, shuffled rows; session 0 has no in-bounce.
    sessions = [_session(i, balls=4, hits=i, ins=i, errors=float(i)) for i in range(5)]
    table = _table(*sessions)
    table = table.select(np.random.default_rng(0).permutation(len(table)))
    m = summarize_sessions(table)
    assert m["sessions"] == 5 and m["balls"] == 20
    assert m["hit_rate"] == {"q25": 0.25, "q50": 0.5, "q75": 0.75, "mean": 0.5}
    assert m["bounce_in_rate"]["q50"] == 0.5
    err = m["bounce_error_m"]
    assert err["sessions_without_in_bounce"] == 1
    assert (err["q25"], err["q50"], err["q75"]) == pytest.approx((1.75, 2.5, 3.25))  # over sessions 1..4 only
    # Pooled error is per in-bounce: (1*1 + 2*2 + 3*3 + 4*4) / 10.
    assert m["pooled"]["bounce_error_m"] == pytest.approx(3.0)
    assert m["strokes"] == {"forehand": 10}
    json.dumps(m, allow_nan=False)


def test_no_in_bounce_at_all_gives_none_not_nan():
    m = summarize_sessions(_table(_session(0, balls=3, hits=1, ins=0)))
    assert m["bounce_error_m"]["q50"] is None and m["pooled"]["bounce_error_m"] is None
    json.dumps(m, allow_nan=False)


def test_returns_count_speed_and_spin_against_the_asked_one():
    # Four hits (one with its spin unknown), one miss; two asked topspin. Spin + is topspin.
    table = shot_table(session=np.zeros(5), hit=[True, True, True, True, False], bounce_in=[True, True, False, True, False],
                       bounce_error=[1.0, 1.0, np.nan, 1.0, np.nan], out_speed=[20.0, 10.0, 30.0, 40.0, np.nan],
                       out_spin_rps=[30.0, -20.0, 25.0, np.nan, np.nan], target_topspin=[True, True, False, False, True])
    r = summarize_sessions(table)["returns"]
    assert r["hits"] == 4 and r["out_speed_m_s"]["q50"] == pytest.approx(25.0)
    assert r["topspin_share"] == pytest.approx(2 / 3) and r["asked_spin_share"] == pytest.approx(1 / 3)
    assert r["in_with_asked_spin"] == 1 and r["in_with_asked_spin_rate"] == pytest.approx(0.2)  # only the first
    no_hits = summarize_sessions(_table(_session(0, balls=3, hits=0, ins=0)))["returns"]
    assert no_hits["hits"] == 0 and no_hits["topspin_share"] is None and no_hits["out_speed_m_s"]["q50"] is None
    json.dumps(no_hits, allow_nan=False)


def test_bad_tables_are_user_errors():
    with pytest.raises(UserError, match="empty"):
        summarize_sessions(shot_table(hit=np.zeros(0, bool)))
    bad = _table(_session(0, balls=3, hits=3, ins=3))
    bad.columns["bounce_error"][1] = np.nan
    with pytest.raises(UserError, match="bounce_error"):
        summarize_sessions(bad)


def _rally(index: int, outcomes: str, start_frame: int = 0) -> dict:
    """Outcomes per shot in time order: 'i' hit and in, 'o' hit but out, 'm' missed."""
    n = len(outcomes)
    ok = np.array([c == "i" for c in outcomes])
    return {"session": np.full(n, index), "hit": np.array([c != "m" for c in outcomes]), "bounce_in": ok,
            "bounce_error": np.where(ok, 1.0, np.nan), "launch_frame": start_frame + 30 * np.arange(n),
            "hitter": np.arange(n) % 2, "stroke": np.full(n, "")}


def test_rally_lengths_stop_at_the_first_failure_in_time_order():
    table = _table(_rally(0, "iiimii"), _rally(1, "o"), _rally(2, "iiiii"), _rally(3, "iio"))
    table = table.select(np.random.default_rng(1).permutation(len(table)))  # rows out of time order
    rallies, length, first_fail = rally_lengths(table)
    assert rallies.tolist() == [0, 1, 2, 3] and length.tolist() == [3, 0, 5, 2]
    assert first_fail[2] == -1
    assert table["launch_frame"][first_fail[0]] == 90 and not table["hit"][first_fail[0]]
    m = summarize_rallies(table)
    assert m["length"] == {"mean": 2.5, "median": 2.5, "max": 5, "histogram": [1, 0, 1, 1, 0, 1]}
    assert m["longest_rally"] == 2 and m["unfinished"] == 1
    # Rally 0 ends with player 1 missing (shot 3), rally 1 with player 0 hitting out, rally 3 with player 0 out.
    assert m["ended_by"] == {"0": {"missed": 0, "out": 2}, "1": {"missed": 1, "out": 0}}
    assert m["received"] == {"0": {"balls": 9, "hit": 9, "in": 7}, "1": {"balls": 6, "hit": 5, "in": 5}}, "every shot, rally ends or not"
    json.dumps(m, allow_nan=False)


def _record(root_pos: np.ndarray, fps: float = 30.0) -> MatchRecord:
    t = len(root_pos)
    rotations = np.zeros((1, t, NUM_JOINTS, 4))
    rotations[..., 0] = 1.0
    return MatchRecord(fps=fps, players=[PlayerInfo("test", side=-1)], root_pos=root_pos[None], rotations=rotations,
                       phase=np.zeros((1, t)), ball_pos=np.full((t, 3), np.nan), shots=shot_table(hit=[False]))


def test_motion_quality_of_known_motions():
    t = np.arange(40) / 30.0
    standing = rest_positions()[0]
    # Sliding over the ground at 0.3 m/s with flat feet: 1 cm per frame, and no jerk.
    glide = standing + np.stack([0.3 * t, np.zeros_like(t), np.zeros_like(t)], axis=1)
    m = motion_quality([_record(glide)])
    (p,) = m["players"]
    assert p["frames"] == 40 and p["names"] == ["test"]
    assert p["foot_sliding_cm"] == pytest.approx(1.0) and p["jitter_1e3_m_s3"] == pytest.approx(0.0, abs=1e-6)
    assert p["foot_contact_share"] == pytest.approx(1.0)
    # Lifted off the ground along x = c t^3: every joint's third derivative is 6 c; no contact.
    lifted = standing + np.stack([2.0 * t**3, np.zeros_like(t), np.full_like(t, 0.5)], axis=1)
    (p,) = motion_quality([_record(lifted)])["players"]
    assert p["jitter_1e3_m_s3"] == pytest.approx(12.0 / 1000.0, rel=1e-6) and p["foot_sliding_cm"] is None


def test_report_holds_the_tables(tmp_path):
    table = _table(*[_session(i, balls=15, hits=12, ins=9) for i in range(3)])
    metrics = {"sessions": summarize_sessions(table), "rallies": summarize_rallies(_table(_rally(0, "iim"))),
               "motion": motion_quality([_record(np.tile(rest_positions()[0], (10, 1)))])}
    path = write_report(metrics, tmp_path / "report.md")
    text = path.read_text()
    assert "| hit rate | 0.80 | 0.80 | 0.80 |" in text and "| bounce-in rate | 0.60 |" in text
    assert "0.85/0.92/1.00" in text and "1.49/1.74/1.93" in text
    assert "| 2 | 1 |" in text  # one rally of length 2
    assert "Motion quality" in text
    assert "Returns: median n/a m/s off the racket; topspin share n/a" in text  # 36 hits, no speed or spin known
    assert write_report(metrics["sessions"], tmp_path / "s.md").read_text().count("##") == 1
    with pytest.raises(UserError):
        write_report({}, tmp_path / "none.md")
