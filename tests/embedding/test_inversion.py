import torch

from tennislab.embedding.features import pose_features
from tennislab.embedding.inversion import fit_latents
from tennislab.humanoid.skeleton import joint_offsets
from tennislab.motion.generator import generate_clips


def _clip_features(embedding, frames: int) -> torch.Tensor:
    clip = next(iter(generate_clips(embedding.style, 0.2, seed=5)))
    offsets = torch.as_tensor(joint_offsets(embedding.shape), dtype=torch.float32)
    root = torch.as_tensor(clip.root_pos[: frames + 2], dtype=torch.float32)
    rot = torch.as_tensor(clip.rotations[: frames + 2], dtype=torch.float32)
    return pose_features(root, rot, offsets, clip.fps)[None]


def test_optimised_latents_follow_motion_better_than_the_encoder_and_replay_exactly(embedding):
    target = _clip_features(embedding, 30)
    encoder_only = fit_latents(embedding, target, iterations=0)
    fitted = fit_latents(embedding, target, iterations=10)
    assert fitted.latents.shape == (1, 30, embedding.latent_dim) and fitted.features.shape == (1, 30, 288)
    assert fitted.latents.abs().max() <= 4.0 + 1e-6, "latents stay inside the character's clip"
    assert fitted.root_error_m.mean() < encoder_only.root_error_m.mean()
    # The fit is closed loop: decoding its latents from the first frame gives its frames.
    from tennislab.embedding.rollout import Rollout

    rollout = Rollout(embedding, target[:, 0], decode_poses=False)
    replay = torch.stack([rollout.step(z).features for z in fitted.latents[0][:, None]], dim=1)
    assert torch.allclose(replay, fitted.features, atol=1e-4)


def test_bad_targets_are_refused(embedding):
    import pytest

    with pytest.raises(ValueError):
        fit_latents(embedding, torch.zeros(1, 1, 288))


def test_latent_reach_reports_metre_errors_on_clips_long_enough(embedding):
    import numpy as np

    from tennislab.embedding.data import clip_features
    from tennislab.embedding.quality import latent_reach

    clip = next(iter(generate_clips(embedding.style, 0.2, seed=6)))
    features = clip_features(clip, 0.2, np.random.default_rng(0))
    reach = latent_reach(embedding, [features], frames=20, iterations=3)
    assert reach["clips"] == 1 and 0.0 < reach["root_error_mean_m"] <= reach["root_error_p95_m"] < 5.0
    assert latent_reach(embedding, [features], frames=10_000)["clips"] == 0
