"""The paper's evaluation statistics (sections 9.2, 9.3) from shot tables and match records.

- Sessions (9.2): per session (the shot table's `session` column) the hit rate (hit / balls),
  bounce-in rate (bounce_in / balls) and bounce-position error (mean `bounce_error` over the
  in-bounces, NaN without any); Table 1 reports their 25/50/75 % quantiles over sessions, so do
  we (sessions without an in-bounce leave the error quantiles, and are counted).
- Rallies (9.3): a rally's length is its number of successful returns (hit and bounced in) before
  the first failure, rows ordered by launch frame; the paper's longest shown rally is 38 shots.
- Motion quality (Table 3): jitter (10^3 m/s^3) and foot sliding (cm) of the players' motion,
  pooled over frames by tennislab.motion.stats.

Everything returned is JSON-ready: plain floats, ints and lists, None where undefined.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from tennislab.errors import UserError
from tennislab.eval.record import MatchRecord, ShotTable
from tennislab.io import write_text

QUANTILES = (0.25, 0.5, 0.75)
# Fed-full rows of the paper (Table 1 quantiles over 10K sessions of 15 balls; Table 3).
PAPER_TABLE1 = {"hit_rate": (0.85, 0.92, 1.00), "bounce_in_rate": (0.77, 0.85, 0.92), "bounce_error_m": (1.49, 1.74, 1.93)}
PAPER_TABLE3 = {"jitter_1e3_m_s3": 0.51, "foot_sliding_cm": 1.46}
PAPER_LONGEST_RALLY = 38


@dataclasses.dataclass(frozen=True)
class SessionRates:
    """Per-session figures, one entry per distinct session index (ascending)."""

    session: np.ndarray
    balls: np.ndarray
    hit_rate: np.ndarray
    bounce_in_rate: np.ndarray
    bounce_error_m: np.ndarray
    """mean error over the session's in-bounces, NaN where it has none"""


def _groups(shots: ShotTable) -> tuple[np.ndarray, np.ndarray]:
    """Distinct session indices and each row's group number."""
    if len(shots) == 0:
        raise UserError("the shot table is empty: nothing to evaluate")
    return np.unique(shots["session"], return_inverse=True)


def session_rates(shots: ShotTable) -> SessionRates:
    sessions, group = _groups(shots)
    n = len(sessions)
    balls = np.bincount(group, minlength=n)
    bounce_in = shots["bounce_in"]
    error = shots["bounce_error"]
    if not np.isfinite(error[bounce_in]).all():
        raise UserError("shot table has in-bounces without a finite bounce_error")
    in_count = np.bincount(group, weights=bounce_in, minlength=n)
    error_sum = np.bincount(group[bounce_in], weights=error[bounce_in], minlength=n)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_error = np.where(in_count > 0, error_sum / in_count, np.nan)
    return SessionRates(
        session=sessions, balls=balls, hit_rate=np.bincount(group, weights=shots["hit"], minlength=n) / balls,
        bounce_in_rate=in_count / balls, bounce_error_m=mean_error,
    )


def _number(x: float) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def _quantiles(values: np.ndarray) -> dict[str, float | None]:
    values = values[np.isfinite(values)]
    if len(values) == 0:
        return {"q25": None, "q50": None, "q75": None, "mean": None}
    q25, q50, q75 = np.quantile(values, QUANTILES)
    return {"q25": _number(q25), "q50": _number(q50), "q75": _number(q75), "mean": _number(values.mean())}


def summarize_sessions(shots: ShotTable) -> dict[str, Any]:
    """Table 1's statistics: quantiles over sessions of the per-session rates, plus the pooled rates."""
    rates = session_rates(shots)
    bounce_in = shots["bounce_in"]
    return {
        "kind": "sessions",
        "sessions": int(len(rates.session)),
        "balls": int(len(shots)),
        "balls_per_session": _quantiles(rates.balls.astype(float)),
        "hit_rate": _quantiles(rates.hit_rate),
        "bounce_in_rate": _quantiles(rates.bounce_in_rate),
        "bounce_error_m": {
            **_quantiles(rates.bounce_error_m),
            "sessions_without_in_bounce": int(np.isnan(rates.bounce_error_m).sum()),
        },
        "pooled": {
            "hit_rate": _number(shots["hit"].mean()),
            "bounce_in_rate": _number(bounce_in.mean()),
            "bounce_error_m": _number(shots["bounce_error"][bounce_in].mean()) if bounce_in.any() else None,
        },
        "strokes": {str(k): int(v) for k, v in zip(*np.unique(shots["stroke"][shots["hit"]], return_counts=True))},
        "returns": summarize_returns(shots),
    }


def summarize_returns(shots: ShotTable) -> dict[str, Any]:
    """What the hits sent back: their speed off the racket and their spin against the asked one.

    Eq. 9 pays nothing for a return with the wrong spin, and a slow slice is a ball the other
    player of a rally was never trained on, so the bounce-in rate alone hides both."""
    hit = shots["hit"]
    spin = shots["out_spin_rps"]
    known = hit & np.isfinite(spin)
    asked = known & ((spin > 0) == shots["target_topspin"])
    in_asked = shots["bounce_in"] & asked
    share = (lambda mask: _number(mask.sum() / known.sum())) if known.any() else (lambda mask: None)
    return {
        "hits": int(hit.sum()),
        "out_speed_m_s": _quantiles(shots["out_speed"][hit]),
        "topspin_share": share(known & (spin > 0)),
        "asked_spin_share": share(asked),
        "in_with_asked_spin": int(in_asked.sum()),
        "in_with_asked_spin_rate": _number(in_asked.mean()),
    }


def rally_lengths(shots: ShotTable) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per rally (session index, ascending): its length, and the row of its first failure (-1 if
    the record ended before one), rows in the table's own order."""
    rallies, group = _groups(shots)
    order = np.lexsort((shots["launch_frame"], group))  # by rally, then by time
    g = group[order]
    start = np.searchsorted(g, np.arange(len(rallies)))
    position = np.arange(len(g)) - start[g]
    failed = ~(shots["hit"][order] & shots["bounce_in"][order])
    size = np.bincount(g, minlength=len(rallies))
    length = size.copy()
    np.minimum.at(length, g[failed], position[failed])
    first_fail = np.full(len(rallies), -1)
    ended = length < size
    first_fail[ended] = order[start[ended] + length[ended]]
    return rallies, length, first_fail


def summarize_rallies(shots: ShotTable) -> dict[str, Any]:
    """Rally lengths (mean, median, max, histogram) and how the finished rallies ended."""
    rallies, length, first_fail = rally_lengths(shots)
    ended = first_fail >= 0
    rows = first_fail[ended]
    missed = ~shots["hit"][rows]
    hitters = shots["hitter"][rows]
    return {
        "kind": "rallies",
        "rallies": int(len(rallies)),
        "shots": int(len(shots)),
        "length": {
            "mean": _number(length.mean()), "median": _number(np.median(length)), "max": int(length.max()),
            "histogram": np.bincount(length).tolist(),
        },
        "longest_rally": int(rallies[np.argmax(length)]),
        "unfinished": int((~ended).sum()),
        "received": {
            str(int(h)): {"balls": int((shots["hitter"] == h).sum()), "hit": int((shots["hit"] & (shots["hitter"] == h)).sum()),
                          "in": int((shots["bounce_in"] & (shots["hitter"] == h)).sum())}
            for h in np.unique(shots["hitter"])
        },
        "ended_by": {
            str(int(h)): {"missed": int((missed & (hitters == h)).sum()), "out": int((~missed & (hitters == h)).sum())}
            for h in np.unique(hitters)
        },
    }


def motion_quality(records: Iterable[MatchRecord]) -> dict[str, Any]:
    """Table 3's jitter and foot sliding per player slot (0 near, 1 far), pooled over all frames
    of the records (the paper's figures are of the simulated players' motion)."""
    from tennislab.motion.stats import motion_stats

    records = list(records)
    if not records:
        raise UserError("no match records to measure motion quality on")
    slots = max(len(r.players) for r in records)
    out = []
    for i in range(slots):
        stats = motion_stats(r.player_clip(i) for r in records if i < len(r.players))
        out.append({
            "player": i, "names": sorted({r.players[i].name for r in records if i < len(r.players)}),
            "frames": stats.frames, "jitter_1e3_m_s3": _number(stats.jitter_1e3_m_s3),
            "foot_sliding_cm": _number(stats.foot_sliding_cm), "foot_contact_share": _number(stats.foot_contact_share),
        })
    return {"kind": "motion", "records": len(records), "players": out}


def _fmt(x: float | None, digits: int = 2) -> str:
    return "n/a" if x is None else f"{x:.{digits}f}"


def _session_section(m: dict[str, Any]) -> list[str]:
    lines = [
        "## Sessions (paper 9.2, Table 1)", "",
        f"{m['sessions']} sessions, {m['balls']} balls (median {_fmt(m['balls_per_session']['q50'], 0)} per session).", "",
        "| metric | 25% | 50% | 75% | mean | pooled | paper Fed-full 25/50/75% |",
        "|---|---|---|---|---|---|---|",
    ]
    for key, label in (("hit_rate", "hit rate"), ("bounce_in_rate", "bounce-in rate"), ("bounce_error_m", "bounce-pos err (m)")):
        q = m[key]
        paper = "/".join(f"{v:.2f}" for v in PAPER_TABLE1[key])
        lines.append(f"| {label} | {_fmt(q['q25'])} | {_fmt(q['q50'])} | {_fmt(q['q75'])} | {_fmt(q['mean'])} | {_fmt(m['pooled'][key])} | {paper} |")
    lines += ["", f"Sessions without an in-bounce (left out of the error quantiles): {m['bounce_error_m']['sessions_without_in_bounce']}."]
    if m["strokes"]:
        lines += ["", "Hits by stroke: " + ", ".join(f"{k or '?'} {v}" for k, v in m["strokes"].items()) + "."]
    r = m["returns"]
    if r["hits"]:
        lines += ["", f"Returns: median {_fmt(r['out_speed_m_s']['q50'], 1)} m/s off the racket; topspin share {_fmt(r['topspin_share'])}, "
                  f"the asked spin {_fmt(r['asked_spin_share'])}; {r['in_with_asked_spin']} in with the asked spin "
                  f"(rate {_fmt(r['in_with_asked_spin_rate'], 3)})."]
    return lines


def _rally_section(m: dict[str, Any]) -> list[str]:
    length = m["length"]
    lines = [
        "## Rallies (paper 9.3)", "",
        f"{m['rallies']} rallies, {m['shots']} shots; length = successful returns before the first failure.", "",
        "| mean | median | max | paper's longest |", "|---|---|---|---|",
        f"| {_fmt(length['mean'])} | {_fmt(length['median'], 1)} | {length['max']} (rally {m['longest_rally']}) | {PAPER_LONGEST_RALLY} |",
        "", "| length | rallies |", "|---|---|",
    ]
    lines += [f"| {n} | {c} |" for n, c in enumerate(length["histogram"]) if c]
    ends = ", ".join(f"player {h}: {e['missed']} missed, {e['out']} out" for h, e in m["ended_by"].items()) or "none"
    lines += ["", f"Ended by: {ends}; unfinished when the record ended: {m['unfinished']}."]
    return lines


def _motion_section(m: dict[str, Any]) -> list[str]:
    lines = [
        "## Motion quality (paper Table 3)", "",
        "| player | frames | jitter (10^3 m/s^3) | foot sliding (cm) |", "|---|---|---|---|",
    ]
    lines += [
        f"| {p['player']} ({', '.join(p['names'])}) | {p['frames']} | {_fmt(p['jitter_1e3_m_s3'])} | {_fmt(p['foot_sliding_cm'])} |"
        for p in m["players"]
    ]
    lines.append(f"| paper Fed-full | | {PAPER_TABLE3['jitter_1e3_m_s3']:.2f} | {PAPER_TABLE3['foot_sliding_cm']:.2f} |")
    return lines


_SECTIONS = {"sessions": _session_section, "rallies": _rally_section, "motion": _motion_section}


def write_report(metrics: dict[str, Any], path: str | Path, title: str = "Evaluation") -> Path:
    """A short markdown report of `metrics`: a dict holding any of 'sessions', 'rallies' and
    'motion' (the outputs of summarize_sessions, summarize_rallies and motion_quality), or one
    of those outputs on its own."""
    parts: Sequence[dict] = [metrics] if "kind" in metrics else [metrics[k] for k in _SECTIONS if k in metrics]
    if not parts or any(p.get("kind") not in _SECTIONS for p in parts):
        raise UserError(f"nothing to report: metrics must hold {', '.join(_SECTIONS)} summaries")
    lines = [f"# {title}", ""]
    for part in parts:
        lines += _SECTIONS[part["kind"]](part) + [""]
    path = Path(path)
    write_text(path, "\n".join(lines))
    return path
