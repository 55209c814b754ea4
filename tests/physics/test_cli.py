import json

import numpy as np
import pytest

from tennislab import cli


def run(capsys, *argv):
    code = cli.main(["ball", *argv])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_json_has_constants_events_and_a_trajectory_every_dt(capsys):
    code, out, _ = run(capsys, "--pos", "0", "11", "1", "--vel", "0", "-30", "5", "--spin", "200", "0", "0",
                       "--seconds", "2", "--dt", "0.01", "--json")
    assert code == 0
    data = json.loads(out)
    assert set(["mass_kg", "radius_m", "air_density", "drag_coefficient", "gravity"]) <= set(data["constants"])
    assert data["constants"]["drag_coefficient"] == 0.55
    traj = data["trajectory"]
    assert len(traj) == 201 and np.allclose([s["t"] for s in traj], np.arange(201) * 0.01)
    assert traj[0]["pos"] == [0.0, 11.0, 1.0] and traj[0]["spin"] == [200.0, 0.0, 0.0]
    bounces = [e for e in data["events"] if e["type"] == "bounce"]
    assert len(bounces) >= 1
    e = bounces[0]
    assert set(e) == {"type", "t", "pos", "vel_before", "vel_after", "spin_before", "spin_after"}
    assert e["vel_before"][2] < 0 < e["vel_after"][2] and -11.885 < e["pos"][1] < 0
    # The trajectory passes through the bounce: lowest sample near the ball's radius.
    assert min(s["pos"][2] for s in traj) >= data["constants"]["radius_m"] - 1e-6


def test_net_contact_is_an_event_and_surface_and_params_apply(capsys):
    code, out, _ = run(capsys, "--pos", "0", "-3", "0.5", "--vel", "0", "30", "0", "--seconds", "0.5",
                       "--surface", "clay", "--params.mass-kg", "0.058", "--json")
    data = json.loads(out)
    assert code == 0 and data["events"][0]["type"] == "net"
    assert data["surface"]["name"] == "clay" and data["constants"]["mass_kg"] == 0.058


def test_human_summary(capsys):
    code, out, _ = run(capsys, "--pos", "0", "11", "1", "--vel", "0", "-30", "5")
    assert code == 0 and "bounce" in out and "end: pos" in out


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--pos", "0", "0", "nan", "--vel", "0", "1", "0"], "finite"),
        (["--pos", "0", "0", "0.01", "--vel", "0", "1", "0"], "below the ground"),
        (["--pos", "0", "0", "--vel", "0", "1", "0"], "3 values"),
        (["--pos", "0", "0", "1", "--vel", "0", "1", "0", "--spin", "1", "2", "3", "4"], "3 values"),
        (["--pos", "0", "0", "1", "--vel", "0", "1", "0", "--surface", "ice"], "unknown surface"),
        (["--pos", "0", "0", "1", "--vel", "0", "1", "0", "--dt", "0"], "positive"),
        (["--pos", "0", "0", "1", "--vel", "0", "1", "0", "--params.radius-m", "-1"], "positive"),
    ],
)
def test_bad_input_is_a_clean_error(capsys, argv, message):
    code, out, err = run(capsys, *argv)
    assert code == 2 and message in err and "Traceback" not in err and out == ""
