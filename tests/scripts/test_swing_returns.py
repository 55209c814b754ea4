import json
import subprocess
import sys

from tennislab.motion.dataset import write_dataset
from tennislab.motion.generator import generate_clips
from tests.conftest import REPO


def test_a_datasets_aimed_swings_land_in_on_their_labelled_step_and_not_two_frames_off(tmp_path):
    write_dataset(tmp_path / "lib", generate_clips("rh1", 1.0, 3, swings="aimed"))
    run = subprocess.run([sys.executable, str(REPO / "scripts" / "swing_returns.py"), "--dataset", str(tmp_path / "lib"), "--offsets", "-2", "2"],
                         capture_output=True, text=True, check=True, cwd=REPO)
    out = json.loads(run.stdout)
    by = out["by_frame_offset"]
    assert out["contacts"] > 5 and set(by) == {"-2", "0", "2"}, "the label itself is always measured"
    assert by["0"]["in"] == out["in"], "offset 0 is the labelled step the other figures measure"
    assert by["0"]["in"] > 0.8 > max(by["-2"]["in"], by["2"]["in"]), "aimed faces are solved for the labelled step alone"
    assert sum(v["fastest_step"] for v in by.values()) <= 1.0 + 1e-9
    assert out["in_at_some_offset"] >= by["0"]["in"]
