import pytest
import torch

from tennislab.cli import main
from tennislab.control.policy import Controller
from tennislab.control.train import STAGE_PPO, TrainArgs, run
from tennislab.errors import UserError
from tennislab.rl.ppo import PPOConfig, read_checkpoint
from tests.conftest import REPO, RH2_VAE


def test_checkpoint_loads_as_a_controller(tiny_checkpoint, embedding):
    controller = Controller.load(tiny_checkpoint)
    assert controller.style == "rh2" and controller.task.stage == 1
    actions = controller.act(torch.zeros(3, 336))
    assert actions.shape == (3, embedding.latent_dim + 3) and torch.isfinite(actions).all()


def test_next_stage_starts_from_the_previous_weights_with_its_own_noise(tiny_checkpoint, tmp_path):
    ppo = PPOConfig(schedule="fixed", hidden_dims=(32,), horizon=4, num_mini_batches=1, num_epochs=1)
    out = tmp_path / "stage2"
    run(TrainArgs(out=out, stage=2, style="rh2", embedding=RH2_VAE, init_from=tiny_checkpoint, iterations=1, num_envs=4,
                  launch_pool=8, progress_bar=False, ppo=ppo))
    state = read_checkpoint(out / "latest.pt")
    assert state["meta"]["stage"] == 2 and state["ppo"]["learning_rate"] == STAGE_PPO[2][0]
    std = state["actor_state_dict"]["distribution.std_param"]
    assert torch.allclose(std, torch.full_like(std, STAGE_PPO[2][1]))
    with pytest.raises(UserError):  # the folder now holds a run
        run(TrainArgs(out=out, stage=2, embedding=RH2_VAE, iterations=1, num_envs=4, launch_pool=8, progress_bar=False, ppo=ppo))


def test_the_bounce_scale_reaches_the_task_and_must_be_positive(tmp_path, capsys):
    from tennislab.control.env import RewardConfig
    from tennislab.control.train import make_task

    assert make_task(TrainArgs(out=tmp_path, stage=3)).reward.bounce_scale == RewardConfig().bounce_scale
    assert make_task(TrainArgs(out=tmp_path, stage=3, bounce_scale=0.01)).reward.bounce_scale == 0.01
    assert main(["control", "train", "--out", str(tmp_path / "x"), "--stage", "3", "--bounce-scale", "0"]) == 2
    assert "bounce-scale" in capsys.readouterr().err


def test_cli_rejects_a_bad_stage(tmp_path, capsys):
    assert main(["control", "train", "--out", str(tmp_path / "x"), "--stage", "5"]) == 2
    assert "stage" in capsys.readouterr().err


@pytest.mark.parametrize("name, style, aim_face", [("rh1", "rh1", False), ("rh2", "rh2", False), ("lh2", "lh2", False), ("rh1_aim", "rh1", True)])
def test_shipped_controllers_load_and_act(name, style, aim_face):
    """The main job plays these: each must load with its own MVAE and give finite actions; the
    one refined with the face aim plays with it."""
    import json

    from tennislab.control.env import observation_size
    from tennislab.control.policy import shipped_policy

    path = REPO / shipped_policy(name)
    controller = Controller.load(path)
    assert controller.style == style and controller.task.stage == 3
    assert controller.task.character.constraints.aim_face == aim_face
    actions = controller.act(torch.zeros(2, observation_size(controller.task.forecast_frames)))
    assert torch.isfinite(actions).all()
    manifest = json.loads((path.parent / "manifest.json").read_text())
    assert manifest["samples_total"] > 0 and "kinematic" in manifest["metrics"]


def test_a_controller_finds_its_motion_vae_from_any_folder_or_names_it(tmp_path, monkeypatch):
    """The shipped controllers name their MVAE relative to the repository: run from elsewhere, a
    shipped one still finds it beside models/control/, and a lone copy says which file is missing."""
    import shutil

    monkeypatch.chdir(tmp_path)
    assert Controller.load(REPO / "models/control/rh1/policy.pt").style == "rh1"
    shutil.copy(REPO / "models/control/rh1/policy.pt", tmp_path / "policy.pt")
    with pytest.raises(UserError, match="its motion VAE models/embedding/rh1/mvae.pt is not found"):
        Controller.load(tmp_path / "policy.pt")
