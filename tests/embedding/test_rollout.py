import numpy as np
import pytest
import torch

from tennislab.cli import main
from tennislab.embedding.rollout import MotionEmbedding, Rollout, phase_contacts, rollout_batch, rollout_clip, start_features
from tennislab.errors import UserError
from tennislab.motion.clip import load_clip


def test_a_batch_decodes_like_its_members_one_by_one(trained):
    embedding, _ = trained
    g = torch.Generator().manual_seed(0)
    start = start_features(embedding, 3, g)
    latents = torch.randn(5, 3, embedding.latent_dim, generator=g)
    root, rot, phase = rollout_batch(embedding, latents, start)
    assert root.shape == (3, 6, 3) and rot.shape == (3, 6, 24, 4) and phase.shape == (3, 6)
    for b in range(3):
        r1, q1, p1 = rollout_batch(embedding, latents[:, b : b + 1], start[b : b + 1])
        assert torch.allclose(r1[0], root[b], atol=1e-5) and torch.allclose(q1[0], rot[b], atol=1e-5)
        assert torch.allclose(p1[0], phase[b], atol=1e-4)
    assert ((phase >= 0) & (phase < 2 * np.pi)).all()


def test_features_only_rollout_matches(trained):
    embedding, _ = trained
    start = embedding.start_poses[:2]
    z = torch.randn(2, embedding.latent_dim)
    a, b = Rollout(embedding, start), Rollout(embedding, start, decode_poses=False)
    fa, fb = a.step(z), b.step(z)
    assert torch.allclose(fa.features, fb.features) and fb.rotations is None
    with pytest.raises(ValueError):
        a.step(torch.zeros(3, embedding.latent_dim))


def test_phase_contacts_at_pi_and_at_the_wrap():
    theta = np.remainder(np.linspace(0.1, 0.1 + 4 * np.pi, 81), 2 * np.pi)
    contacts = phase_contacts(theta)
    own = [c.frame for c in contacts if c.own]
    opp = [c.frame for c in contacts if not c.own]
    assert len(own) == 2 and len(opp) == 2
    for f in own:
        assert theta[f - 1] < np.pi <= theta[f]
    for f in opp:
        assert theta[f] < theta[f - 1]
    assert phase_contacts(theta[::-1].copy()) == []  # running backwards is no contact


def test_rollout_clip_from_a_latent_sequence(trained):
    embedding, _ = trained
    z = torch.randn(30, embedding.latent_dim, generator=torch.Generator().manual_seed(1))
    a = rollout_clip(embedding, 30, latents=z, start_index=0)
    b = rollout_clip(embedding, 30, latents=z, start_index=0)
    c = rollout_clip(embedding, 30, latents=-z, start_index=0)
    assert a.num_frames == 31 and a.fps == embedding.fps
    assert np.array_equal(a.root_pos, b.root_pos)
    assert not np.allclose(a.rotations[1:], c.rotations[1:])
    assert len(a.meta["phase"]) == 31
    with pytest.raises(UserError, match="latent sequence"):
        rollout_clip(embedding, 30, latents=torch.zeros(30, embedding.latent_dim + 1))
    with pytest.raises(UserError, match="start pose"):
        rollout_clip(embedding, 30, start_index=10**6)


def test_sample_command(trained, tmp_path, capsys):
    _, ckpt = trained
    out = tmp_path / "s.npz"
    assert main(["embed", "sample", str(ckpt), "--seconds", "2", "--out", str(out), "--seed", "3"]) == 0
    clip = load_clip(out)
    assert clip.num_frames == 61 and np.isfinite(clip.root_pos).all()
    latents = tmp_path / "z.npy"
    np.save(latents, np.zeros((12, 8), dtype=np.float32))
    out2 = tmp_path / "z.npz"
    assert main(["embed", "sample", str(ckpt), "--latents", str(latents), "--out", str(out2)]) == 0
    assert load_clip(out2).num_frames == 13
    assert main(["embed", "sample", str(ckpt), "--out", str(tmp_path / "x.gif")]) == 2
    assert main(["embed", "sample", str(ckpt), "--latents", str(latents), "--seconds", "1", "--out", str(out2)]) == 2
    assert main(["embed", "sample", str(tmp_path / "none.pt"), "--out", str(out2)]) == 2
    (tmp_path / "bad.pt").write_bytes(b"not a checkpoint")
    assert main(["embed", "sample", str(tmp_path / "bad.pt"), "--out", str(out2)]) == 2
    err = capsys.readouterr().err
    assert "not a readable motion VAE checkpoint" in err and "Traceback" not in err


def test_loading_refuses_foreign_dicts(tmp_path):
    path = tmp_path / "other.pt"
    torch.save({"format": "something-else"}, path)
    with pytest.raises(UserError, match="not a motion VAE checkpoint"):
        MotionEmbedding.load(path)
    torch.save({"version": 1, "actor_state_dict": {}, "rsl_cfg": {}}, path)  # a policy: the same version number
    with pytest.raises(UserError, match=f"{path.name} is not a motion VAE checkpoint"):
        MotionEmbedding.load(path)


@pytest.mark.slow
def test_sample_renders_an_mp4(trained, tmp_path):
    _, ckpt = trained
    out = tmp_path / "s.mp4"
    assert main(["embed", "sample", str(ckpt), "--seconds", "1", "--out", str(out), "--width", "320", "--height", "180"]) == 0
    assert out.stat().st_size > 1000


def test_random_latents_stay_on_the_prior_with_the_asked_correlation():
    from tennislab.embedding.rollout import random_latents

    g = torch.Generator().manual_seed(0)
    for c in (0.0, 0.9):
        z = random_latents(4000, 4, 16, g, c)
        assert abs(float(z.std()) - 1.0) < 0.03 and abs(float(z.mean())) < 0.03
        lag1 = float((z[1:] * z[:-1]).mean())
        assert abs(lag1 - c) < 0.03
    with pytest.raises(UserError):
        random_latents(10, 1, 4, g, 1.0)


def test_fed_back_frames_are_bounded_except_the_court_position():
    import torch

    from tennislab.embedding.rollout import CONDITION_BOUND, bounded_condition

    frame = torch.full((2, 288), 100.0)
    frame[1] = -3.0
    out = bounded_condition(frame)
    assert (out[0, :2] == 100.0).all() and (out[0, 2:] == CONDITION_BOUND).all()
    assert torch.equal(out[1], frame[1])
