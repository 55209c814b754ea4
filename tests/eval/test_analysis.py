"""Fig. 5 analyses: shots land in the right bins, thin bins stay blank, files are written."""

import json

import numpy as np
import pytest
from PIL import Image

from tennislab.errors import UserError
from tennislab.eval.analysis import ANALYSIS_JSON, AnalysisConfig, analyse, fold_to_near_half, write_analyses

from .conftest import shot_table


def _shots(n: int = 2000, seed: int = 0):
    """Random shots where the hit chance falls with speed and with reaction distance."""
    rng = np.random.default_rng(seed)
    speed = rng.uniform(10.0, 30.0, n)
    spin = rng.uniform(-20.0, 20.0, n)
    reach = rng.uniform(0.0, 5.0, n)
    hit = rng.uniform(size=n) < 1.2 - speed / 30.0
    bounce_in = hit & (rng.uniform(size=n) < 0.8)
    side = np.where(rng.uniform(size=n) < 0.5, -1.0, 1.0)
    incoming = np.stack([rng.uniform(-4.0, 4.0, n), side * rng.uniform(1.0, 11.0, n)], axis=1)
    return shot_table(incoming_speed=speed, incoming_spin_rps=spin, reaction_distance=reach, hit=hit,
                      bounce_in=bounce_in, bounce_error=np.where(bounce_in, reach, np.nan), incoming_bounce=incoming,
                      session=np.arange(n) // 15)


def test_bins_match_a_direct_count():
    shots = _shots()
    cfg = AnalysisConfig(min_count=5, speed_bins=4, spin_bins=2, reaction_bin_m=1.0)
    a = analyse(shots, cfg)
    ss = a["speed_spin"]
    assert ss["speed_edges"] == pytest.approx(np.linspace(shots["incoming_speed"].min(), shots["incoming_speed"].max(), 5))
    assert ss["count"].shape == (4, 2) and ss["count"].sum() == len(shots)  # the maximum lands in the last bin
    e = ss["speed_edges"]
    fast_top = (shots["incoming_speed"] >= e[3]) & (shots["incoming_spin_rps"] >= ss["spin_edges"][1])
    assert ss["count"][3, 1] == fast_top.sum()
    assert ss["hit_rate"][3, 1] == pytest.approx(shots["hit"][fast_top].mean())
    assert ss["hit_rate"][0].min() > ss["hit_rate"][3].max()  # slow balls are hit more often
    rd = a["reaction_distance"]
    assert rd["edges"].tolist() == [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]
    reach = shots["reaction_distance"]
    in_bin = (reach >= 2.0) & (reach < 3.0)
    assert rd["count"][2] == in_bin.sum()
    assert rd["bounce_in_rate"][2] == pytest.approx(shots["bounce_in"][in_bin].mean())
    # The error is reach itself here, so each bin's mean error lies inside the bin.
    assert np.all((rd["bounce_error_m"] >= rd["edges"][:-1]) & (rd["bounce_error_m"] < rd["edges"][1:]))


def test_bounce_map_folds_the_far_half_and_blanks_thin_cells():
    assert fold_to_near_half(np.array([[1.0, 5.0], [1.0, -5.0]])).tolist() == [[-1.0, -5.0], [1.0, -5.0]]
    # 30 hit shots at (2, -3.5) (near half) and 30 missed at (-2, 3.5) (far half: folds onto the same
    # cell), 3 shots in another cell, one NaN bounce, one far outside the map.
    xy = [[2.0, -3.5]] * 30 + [[-2.0, 3.5]] * 30 + [[-3.0, -8.5]] * 3 + [[np.nan, np.nan], [0.0, -40.0]]
    hit = [True] * 30 + [False] * 30 + [True] * 3 + [True, True]
    shots = shot_table(incoming_bounce=xy, hit=hit)
    bp = analyse(shots, AnalysisConfig(min_count=20, court_cell_m=1.0))["bounce_position"]
    i = np.searchsorted(bp["x_edges"], 2.0) - 1
    j = np.searchsorted(bp["y_edges"], -3.5) - 1
    assert bp["x_edges"][i] < 2.0 < bp["x_edges"][i + 1] and bp["y_edges"][j] < -3.5 < bp["y_edges"][j + 1]
    assert bp["count"][i, j] == 60 and bp["hit_rate"][i, j] == pytest.approx(0.5)
    assert bp["count"].sum() == 63 and bp["outside"] == 2
    thin = bp["count"] == 3
    assert thin.sum() == 1 and np.isnan(bp["hit_rate"][thin]).all()
    assert np.isnan(bp["bounce_error_m"]).all()  # no in-bounces anywhere


def test_write_analyses_writes_pngs_and_json(tmp_path):
    shots = _shots(600)
    paths = write_analyses(shots, tmp_path / "out", AnalysisConfig(min_count=10))
    names = sorted(p.name for p in paths)
    assert names == sorted([ANALYSIS_JSON, "speed_spin_hit_rate.png", "bounce_position_hit_rate.png",
                            "bounce_position_error.png", "reaction_distance.png"])
    for p in paths:
        if p.suffix == ".png":
            with Image.open(p) as im:
                assert im.size[0] > 200 and im.size[1] > 200
    data = json.loads((tmp_path / "out" / ANALYSIS_JSON).read_text())  # strict JSON: blanks are null
    assert data["shots"] == 600 and data["config"]["min_count"] == 10
    assert sum(map(sum, data["speed_spin"]["count"])) == 600
    assert None in sum(data["bounce_position"]["hit_rate"], [])  # cells off the court are blank
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == names  # no temporary files left


def test_bad_input():
    with pytest.raises(UserError, match="empty"):
        analyse(shot_table(hit=np.zeros(0, bool)))
    with pytest.raises(UserError):
        analyse(_shots(20), AnalysisConfig(court_cell_m=0.0))
