"""The analyses of the paper's section 9.5 (Fig. 5) from a large shot table.

(a) hit rate over the incoming ball's launch speed and spin;
(b) hit rate and (c) mean bounce-position error over where the incoming ball bounced on the
    hitter's half (far-half bounces are turned half a turn onto the near half, so 'left' and
    'deep' mean the same for both players);
(d) hit rate, bounce-in rate and bounce error against the reaction distance.

Bins holding fewer than `min_count` shots (in-bounces for the error) are left blank: a rate of 3
shots says nothing. The binned numbers go to analysis.json beside the PNGs, so they can be
tested and re-plotted; NaN (blank) is written as null.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from tennislab.court.geometry import BASELINE_Y, DOUBLES_HALF_WIDTH, court_lines
from tennislab.errors import UserError
from tennislab.eval.record import ShotTable
from tennislab.io import atomic_path, write_json

ANALYSIS_JSON = "analysis.json"


@dataclasses.dataclass(frozen=True)
class AnalysisConfig:
    min_count: int = 20
    """bins with fewer shots (in-bounces, for the error) are blank"""
    speed_bins: int = 10
    spin_bins: int = 10
    """bins over the data's range of incoming speed and spin"""
    court_cell_m: float = 1.0
    """cell size of the bounce-position maps"""
    court_margin_m: float = 2.0
    """how far the bounce maps reach beyond the doubles sidelines and the baseline"""
    reaction_bin_m: float = 0.5
    """bin width of the reaction distance"""

    def validate(self) -> None:
        if self.min_count < 1 or self.speed_bins < 1 or self.spin_bins < 1:
            raise UserError("min_count, speed_bins and spin_bins must be at least 1")
        if not (self.court_cell_m > 0 and self.reaction_bin_m > 0 and self.court_margin_m >= 0):
            raise UserError("court_cell_m and reaction_bin_m must be positive, court_margin_m non-negative")


def _range_edges(values: np.ndarray, bins: int) -> np.ndarray:
    """`bins` equal bins over the finite values' range (a unit-wide range if they are all equal)."""
    finite = values[np.isfinite(values)]
    lo, hi = (float(finite.min()), float(finite.max())) if len(finite) else (0.0, 1.0)
    if hi - lo < 1e-9:
        lo, hi = lo - 0.5, hi + 0.5
    return np.linspace(lo, hi, bins + 1)


def _bin_index(coords: list[np.ndarray], edges: list[np.ndarray]) -> np.ndarray:
    """Flat (C-order) bin of each row over the product of `edges`, -1 outside (or NaN); the last
    edge is inclusive so the data's maximum falls in the last bin."""
    flat = np.zeros(len(coords[0]), dtype=np.int64)
    inside = np.ones(len(coords[0]), dtype=bool)
    for x, e in zip(coords, edges):
        i = np.searchsorted(e, x, side="right") - 1
        i = np.where(x == e[-1], len(e) - 2, i)
        inside &= np.isfinite(x) & (i >= 0) & (i < len(e) - 1)
        flat = flat * (len(e) - 1) + np.clip(i, 0, len(e) - 2)
    return np.where(inside, flat, -1)


def binned_rates(shots: ShotTable, coords: list[np.ndarray], edges: list[np.ndarray], min_count: int) -> dict[str, np.ndarray]:
    """Per bin over `edges`: counts and the hit rate, bounce-in rate and mean error (blank = NaN)."""
    index = _bin_index(coords, edges)
    shape = tuple(len(e) - 1 for e in edges)
    size = int(np.prod(shape))
    keep = index >= 0
    idx = index[keep]
    hit, bounce_in, error = shots["hit"][keep], shots["bounce_in"][keep], shots["bounce_error"][keep]
    count = np.bincount(idx, minlength=size)
    in_count = np.bincount(idx[bounce_in], minlength=size)
    error_sum = np.bincount(idx[bounce_in], weights=error[bounce_in], minlength=size)
    with np.errstate(invalid="ignore", divide="ignore"):
        rates = {
            "hit_rate": np.where(count >= min_count, np.bincount(idx, weights=hit, minlength=size) / count, np.nan),
            "bounce_in_rate": np.where(count >= min_count, in_count / count, np.nan),
            "bounce_error_m": np.where(in_count >= min_count, error_sum / in_count, np.nan),
        }
    out = {"count": count, "in_count": in_count, **rates}
    return {k: v.reshape(shape) for k, v in out.items()} | {"outside": int((~keep).sum())}


def fold_to_near_half(xy: np.ndarray) -> np.ndarray:
    """Bounce points on the far half (y > 0) turned half a turn about the centre onto the near half."""
    far = xy[:, 1] > 0
    return np.where(far[:, None], -xy, xy)


def analyse(shots: ShotTable, cfg: AnalysisConfig = AnalysisConfig()) -> dict[str, dict[str, Any]]:
    """The three analyses' bin edges and binned numbers (arrays; NaN where blank)."""
    cfg.validate()
    if len(shots) == 0:
        raise UserError("the shot table is empty: nothing to analyse")
    speed, spin = shots["incoming_speed"], shots["incoming_spin_rps"]
    speed_edges, spin_edges = _range_edges(speed, cfg.speed_bins), _range_edges(spin, cfg.spin_bins)
    half_x = DOUBLES_HALF_WIDTH + cfg.court_margin_m
    nx = int(np.ceil(2 * half_x / cfg.court_cell_m))
    ny = int(np.ceil((BASELINE_Y + cfg.court_margin_m) / cfg.court_cell_m))
    x_edges = -nx * cfg.court_cell_m / 2 + cfg.court_cell_m * np.arange(nx + 1)
    y_edges = -ny * cfg.court_cell_m + cfg.court_cell_m * np.arange(ny + 1)
    bounce = fold_to_near_half(shots["incoming_bounce"])
    reach = shots["reaction_distance"]
    top = np.nanmax(reach) if np.isfinite(reach).any() else cfg.reaction_bin_m
    reach_edges = cfg.reaction_bin_m * np.arange(int(np.floor(top / cfg.reaction_bin_m)) + 2)
    return {
        "speed_spin": {"speed_edges": speed_edges, "spin_edges": spin_edges,
                       **binned_rates(shots, [speed, spin], [speed_edges, spin_edges], cfg.min_count)},
        "bounce_position": {"x_edges": x_edges, "y_edges": y_edges,
                            **binned_rates(shots, [bounce[:, 0], bounce[:, 1]], [x_edges, y_edges], cfg.min_count)},
        "reaction_distance": {"edges": reach_edges, **binned_rates(shots, [reach], [reach_edges], cfg.min_count)},
    }


def _json_ready(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _json_ready(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        if value.dtype.kind == "f":
            return np.where(np.isfinite(value), value, None).tolist()
        return value.tolist()
    return value


def _heatmap(ax, x_edges, y_edges, values, count, label: str, min_count: int, counted: str = "shots") -> None:
    """values (nx, ny) over the edges; blank bins stay the background, counts written in each cell."""
    import matplotlib as mpl

    ax.set_facecolor("0.75")  # blank bins show as grey, court lines (white) stay visible
    mesh = ax.pcolormesh(x_edges, y_edges, np.ma.masked_invalid(values.T), cmap=mpl.colormaps["viridis"], shading="flat")
    ax.figure.colorbar(mesh, ax=ax, label=f"{label} (blank: < {min_count} {counted})")
    xc, yc = (x_edges[1:] + x_edges[:-1]) / 2, (y_edges[1:] + y_edges[:-1]) / 2
    if count.size <= 400:
        shade = mesh.norm(values)  # dark cells get white counts, light and blank ones black
        for i, j in zip(*np.nonzero(count)):
            ax.text(xc[i], yc[j], str(count[i, j]), ha="center", va="center", fontsize=5,
                    color="white" if shade[i, j] < 0.5 else "black")


def _court_half(ax) -> None:
    """The near half's lines (and the net) over a bounce map, for orientation."""
    for line in court_lines():
        (x0, y0), (x1, y1) = line.start, line.end
        y0, y1 = min(y0, 0.0), min(y1, 0.0)
        if (x0, y0) != (x1, y1):
            ax.plot([x0, x1], [y0, y1], color="white", lw=1.0, alpha=0.9)
    ax.axhline(0.0, color="white", lw=2.0, ls="--")
    ax.set_aspect("equal")


def _save(fig, path: Path) -> Path:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=120, bbox_inches="tight")
    return path


def write_analyses(shots: ShotTable, out_dir: str | Path, cfg: AnalysisConfig = AnalysisConfig()) -> list[Path]:
    """Write Fig. 5's plots (PNG) and analysis.json to `out_dir`; returns the paths written."""
    from matplotlib.figure import Figure  # no pyplot: no global state, no GUI backend

    out_dir = Path(out_dir)
    result = analyse(shots, cfg)
    paths = []

    ss = result["speed_spin"]
    fig = Figure(figsize=(6, 4.5))
    ax = fig.add_subplot()
    _heatmap(ax, ss["speed_edges"], ss["spin_edges"], ss["hit_rate"], ss["count"], "hit rate", cfg.min_count)
    ax.set(xlabel="incoming speed at launch (m/s)", ylabel="incoming spin (rev/s, + topspin)", title="Hit rate by incoming speed and spin")
    paths.append(_save(fig, out_dir / "speed_spin_hit_rate.png"))

    bp = result["bounce_position"]
    for key, label, name in (("hit_rate", "hit rate", "bounce_position_hit_rate.png"),
                             ("bounce_error_m", "mean bounce error (m)", "bounce_position_error.png")):
        fig = Figure(figsize=(5, 5.5))
        ax = fig.add_subplot()
        counted = "shots" if key == "hit_rate" else "in-bounces"
        count = bp["count"] if key == "hit_rate" else bp["in_count"]
        _heatmap(ax, bp["x_edges"], bp["y_edges"], bp[key], count, label, cfg.min_count, counted)
        _court_half(ax)
        ax.set(xlabel="x (m), the hitter's half seen from behind it", ylabel="y (m), net at 0",
               title=f"{label.capitalize()}\nby where the incoming ball bounced")
        paths.append(_save(fig, out_dir / name))

    rd = result["reaction_distance"]
    centres = (rd["edges"][1:] + rd["edges"][:-1]) / 2
    fig = Figure(figsize=(6, 6.5))
    rate_ax, err_ax, count_ax = fig.subplots(3, 1, sharex=True, gridspec_kw={"height_ratios": [3, 3, 1.5]})
    rate_ax.plot(centres, rd["hit_rate"], "o-", label="hit rate")
    rate_ax.plot(centres, rd["bounce_in_rate"], "s-", label="bounce-in rate")
    rate_ax.set(ylabel="rate", ylim=(0, 1.02), title=f"Against reaction distance (bins of < {cfg.min_count} shots left out)")
    rate_ax.legend()
    err_ax.plot(centres, rd["bounce_error_m"], "o-", color="C3")
    err_ax.set(ylabel="bounce error (m)")
    count_ax.bar(centres, rd["count"], width=0.9 * cfg.reaction_bin_m, color="0.6")
    count_ax.set(xlabel="reaction distance (m)", ylabel="shots")
    paths.append(_save(fig, out_dir / "reaction_distance.png"))

    json_path = out_dir / ANALYSIS_JSON
    write_json(json_path, {"config": dataclasses.asdict(cfg), "shots": len(shots), **_json_ready(result)})
    return paths + [json_path]
