import numpy as np
import torch

from tennislab.cli import main
from tennislab.control.balls import INCOMING
from tennislab.control.policy import Controller
from tennislab.control.rally import Rally, RallyConfig, to_court, to_player
from tennislab.eval.rally import RallyArgs
from tennislab.kinematics.rotations import axis_angle_to_quat, quat_apply, quat_geodesic, quat_multiply


def test_player_frames_are_a_half_turn_and_their_own_inverse():
    v = np.array([[1.0, -12.0, 1.5], [-2.0, 3.0, 0.5]])
    assert np.allclose(to_player(v, 1), [[-1.0, 12.0, 1.5], [2.0, -3.0, 0.5]])
    assert np.allclose(to_court(to_player(v, 1), 1), v) and np.allclose(to_player(v, -1), v)
    sides = np.array([-1, 1])
    assert np.allclose(to_player(v, sides), [v[0], [2.0, -3.0, 0.5]])


def test_rallies_run_and_record_both_players(tiny_checkpoint):
    c = Controller.load(tiny_checkpoint)
    rally = Rally(c, c, RallyConfig(rallies=3, points=2, max_seconds=8.0))
    shots = rally.play(progress=False)
    assert len(shots) >= 3 and set(shots["session"]) <= set(range(6))
    # An untrained player misses the feed: each court's rally ends and the machine feeds the next.
    assert (rally.point == 1).all() and rally.over.all()
    assert set(shots["session"]) == set(range(6)), "two rallies on each of three courts"
    assert (shots["hitter"][shots["launch_frame"] == shots["launch_frame"].min()] == 0).all(), "the feed goes to the near player"
    record = rally.record(1, shots)
    assert record.kind == "rally" and [p.side for p in record.players] == [-1, 1]
    assert (record.root_pos[0, :, 1] < 0).all() and (record.root_pos[1, :, 1] > 0).all(), "each player in its half"
    assert record.num_frames == rally.frame


def test_rally_command_writes_its_outputs(tiny_checkpoint, tmp_path, capsys):
    out = tmp_path / "rally"
    code = main(["rally", "--near", str(tiny_checkpoint), "--far", str(tiny_checkpoint), "--courts", "2", "--points", "2", "--max-seconds", "4",
                 "--plan.branches", "2", "--out", str(out), "--width", "160", "--height", "90"])
    assert code == 0
    assert "rallies" in capsys.readouterr().out
    for name in ("rally.mp4", "rally.npz", "shots.npz", "summary.json", "report.md", "config.json"):
        assert (out / name).is_file(), name
    import json

    plan = json.loads((out / "summary.json").read_text())["plan"]
    assert plan["near"]["branches"] == 2 and plan["near"]["planned_balls"] == 4, "every feed is planned (2 courts, 2 points)"
    assert RallyArgs().plan.branches == 8, "the main job plans with 8 replays a ball"
    assert main(["rally", "--near", "nobody"]) == 2


def test_a_physics_rally_counts_its_falls_in_the_summary(tiny_checkpoint, tmp_path, capsys):
    import json

    out = tmp_path / "physics"
    args = ["rally", "--near", str(tiny_checkpoint), "--far", str(tiny_checkpoint), "--courts", "2", "--points", "1",
            "--max-seconds", "1", "--world", "physics", "--plan.branches", "2", "--no-video", "--out", str(out)]
    assert main(args) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["world"] == "physics" and set(summary["falls"]) == {"near", "far"}
    assert all(isinstance(n, int) and n >= 0 for n in summary["falls"].values())
    printed = capsys.readouterr()
    assert "falls" in printed.out
    assert summary["plan"]["near"]["planned_balls"] == 2, "the physics rally's receivers plan their feeds too"
    assert main(args[:-2] + ["--fall-distance-m", "0", "--out", str(tmp_path / "bad")]) == 2
    assert not (tmp_path / "bad").exists()


def test_a_return_is_handed_to_the_other_player_with_a_target_in_the_hitters_opponent_half(tiny_checkpoint):
    c = Controller.load(tiny_checkpoint)
    rally = Rally(c, c, RallyConfig(rallies=1, max_seconds=6.0))
    while rally.point[0] < 0:
        rally.step()
    # Put the fed ball just in front of the near player's racket face, flying into it.
    head = rally.players[0].frame.racket_centre[0].double().numpy()
    normal = quat_apply(rally.players[0].frame.racket_quat[0:1], torch.tensor([[0.0, 0.0, 1.0]]))[0].double().numpy()
    side = 1.0 if normal[1] > 0 else -1.0
    # Close and fast, so that it meets the face within the first substep, before the racket moves on.
    rally.balls.pos[0] = head + side * 0.08 * normal
    rally.balls.vel[0] = -side * 40.0 * normal
    rally.balls.spin[0] = 0.0
    for _ in range(3):
        rally.step()
        if rally.receiver[0] == 1:
            break
    assert rally.receiver[0] == 1 and rally.balls.side[0] == 1 and rally.shots_played[0] == 1
    assert rally.balls.pending["hit"][0] and rally.balls.pending["hitter"][0] == 0
    assert rally.balls.pending["stroke"][0] in ("forehand", "backhand")
    assert rally.balls.shots["hitter"][0] == 1 and rally.balls.state[0] == INCOMING
    assert not rally.balls.shots["hit"][0] and rally.balls.shots["hit_frame"][0] == -1, "the receiver's row starts empty"
    assert rally.balls.shots["session"][0] == rally.balls.pending["session"][0] >= 0, "in the same rally"
    assert rally.balls.shots["target"][0, 1] < 0, "the far player aims at the near half"
    assert rally.target_own[1, 0, 1] > 0, "which, in its own frame, is the half in front of it"
    assert np.allclose(rally.forecast.positions[0, 0], rally.balls.pos[0]), "the receiver's forecast starts where the return is"


def test_the_forecast_a_receiver_sees_starts_where_its_ball_is(tiny_checkpoint):
    """The observation's forecast, as in training (`TennisEnv.observe`): its first frame is the
    ball now, from the step that fed it on (it was a frame ahead when the feed was advanced)."""
    c = Controller.load(tiny_checkpoint)
    rally = Rally(c, c, RallyConfig(rallies=2, max_seconds=3.0))
    checked = 0
    for _ in range(40):
        rally.step()
        coming = rally.balls.state == INCOMING
        assert np.allclose(rally.forecast.positions[coming, 0], rally.balls.pos[coming], atol=1e-6)
        checked += int(coming.sum())
    assert checked >= 20


def test_the_busiest_court_is_the_one_with_the_most_hits_then_shots():
    from tennislab.eval.rally import busiest_court
    from tennislab.eval.record import ShotTable

    shots = ShotTable.empty(6)
    shots.columns["session"][:] = [0, 1, 2, 3, 5, 5]  # two points per court: courts 0, 0, 1, 1, 2, 2
    shots.columns["hit"][:] = [False, False, True, False, False, True]
    assert busiest_court(shots, 3, 2) == 1  # courts 1 and 2 both hit once; court 1 comes first
    shots.columns["hit"][:] = False
    assert busiest_court(shots, 3, 2) == 0


def test_physics_rallies_play_the_simulated_bodies(tiny_checkpoint, tmp_path):
    import pytest

    from tennislab.errors import UserError

    c = Controller.load(tiny_checkpoint)
    rally = Rally(c, c, RallyConfig(rallies=2, max_seconds=2.0, world="physics"))
    rally.play(progress=False)
    for body, character, played in zip(rally.bodies, rally.players, rally.played):
        assert played is body.frame
        assert torch.isfinite(played.positions).all()
        gap = (played.positions - character.frame.positions).norm(dim=-1).mean()
        assert 0.0 < gap < 0.5, "the tracker follows its character, not exactly"
    record = rally.record(0, rally.balls.take_finished())
    assert np.allclose(record.root_pos[0, -1], rally.played[0].root_pos[0].numpy(), atol=1e-5), "the record shows the body"
    with pytest.raises(UserError, match="tracker"):
        RallyConfig(world="physics", tracker=tmp_path / "missing.pt")


def test_the_face_aim_turns_each_courts_receiver_and_sweeps_it_in_the_court_frame(tiny_checkpoint, monkeypatch):
    """Rallies aim the receiver's racket: the near player's on one court, the far player's on the
    other, each swept in the court frame where the ball flies (the far player's frame is a half
    turn); the other player's racket is left alone."""
    import tennislab.control.rally as rally_module

    c = Controller.load(tiny_checkpoint).with_constraints(True)
    rally = Rally(c, c, RallyConfig(rallies=2, max_seconds=2.0))
    rally.receiver[:] = [0, 1]
    turn = np.array([[0.0, 0.3, 0.0], [0.2, 0.0, 0.1]])
    seen = {}

    def aim(balls, sweep, dt, held, cfg):
        seen["heads"] = sweep(turn)
        return turn

    monkeypatch.setattr(rally_module, "aim_faces", aim)
    rally.step()
    centres, quats = seen["heads"]
    k = rally.substeps
    for court, player in enumerate((0, 1)):
        turned = rally.players[player].frame
        centre, quat = rally._court_frame(player, turned.racket_centre, turned.racket_quat)
        assert np.allclose(centres[k, court], centre[court], atol=1e-6) and np.allclose(np.abs((quats[k, court] * quat[court]).sum()), 1.0, atol=1e-6)
        assert rally.played[player] is turned, "the turned frame is what plays"
        plain = rally.players[player].turn_stepped_racket(torch.zeros(2, 3))
        want = quat_multiply(plain.racket_quat[court], axis_angle_to_quat(torch.as_tensor(turn[court], dtype=torch.float32)))
        assert quat_geodesic(turned.racket_quat[court], want) < 1e-3, "the receiver's racket turned in its own head frame"
        other = 1 - court
        assert torch.allclose(turned.racket_quat[other], plain.racket_quat[other]), "the player not receiving is not turned"


def test_the_physics_rallys_face_aim_sweeps_the_simulated_rackets(tiny_checkpoint, monkeypatch):
    """In a physics rally the receiver's sweep ends where its simulated racket is after the real
    step (trial steps toward the turned target), in the court frame, with the physics world's aim."""
    import tennislab.control.rally as rally_module
    from tennislab.control.face import PHYSICS_FACE_AIM

    c = Controller.load(tiny_checkpoint).with_constraints(True)
    rally = Rally(c, c, RallyConfig(rallies=2, max_seconds=2.0, world="physics"))
    rally.receiver[:] = [0, 1]
    seen = {}

    def aim(balls, sweep, dt, held, cfg):
        seen["heads"], seen["cfg"] = sweep(np.zeros((2, 3))), cfg
        return np.zeros((2, 3))

    monkeypatch.setattr(rally_module, "aim_faces", aim)
    monkeypatch.setattr(rally_module, "within_reach", lambda balls, centres, frames: np.ones(2, bool))
    rally.step()
    centres, _ = seen["heads"]
    k = rally.substeps
    assert seen["cfg"] is PHYSICS_FACE_AIM
    for court, player in enumerate((0, 1)):
        played = rally.played[player]
        centre, _ = rally._court_frame(player, played.racket_centre, played.racket_quat)
        assert np.allclose(centres[k, court], centre[court], atol=1e-5), "the receiver's simulated racket after the step"
        target, _ = rally._court_frame(player, rally.players[player].frame.racket_centre, rally.players[player].frame.racket_quat)
        assert not np.allclose(centres[k, court], target[court], atol=1e-3), "not its target's racket"


def test_the_reach_moves_each_courts_receiver_by_a_court_frame_shift(tiny_checkpoint, monkeypatch):
    """Rallies give the reach shifts in the court frame, where the ball flies: the far player's
    racket moves by the same court-frame shift as the near one's (its own frame is a half turn),
    and the player not receiving stays where it was."""
    import tennislab.control.rally as rally_module

    c = Controller.load(tiny_checkpoint).with_constraints(reach_ball=True)
    rally = Rally(c, c, RallyConfig(rallies=2, max_seconds=2.0))
    rally.receiver[:] = [0, 1]
    shift = np.array([[0.1, 0.0, -0.1], [0.2, 0.1, 0.0]])
    seen = {}

    def reach(balls, sweep, dt, held, substeps, cfg):
        sweep(np.zeros((2, 3)))
        seen["plain"] = [rally._court_frame(p, rally.players[p].frame.racket_centre, rally.players[p].frame.racket_quat)[0] for p in (0, 1)]
        sweep(shift)
        return shift

    monkeypatch.setattr(rally_module, "reach_balls", reach)
    rally.step()
    for court, player in enumerate((0, 1)):
        moved, _ = rally._court_frame(player, rally.played[player].racket_centre, rally.played[player].racket_quat)
        assert np.allclose(moved[court], seen["plain"][player][court] + shift[court], atol=1e-4)
        other = 1 - court
        assert np.allclose(moved[other], seen["plain"][player][other], atol=1e-6), "the player not receiving is not moved"
