import numpy as np
import pytest
import torch

from tennislab.embedding.data import Windows, clip_features, kept_shot_mask, load_motion_data
from tennislab.errors import UserError
from tennislab.motion.dataset import load_dataset, write_dataset
from tennislab.motion.phase import clip_phase


def test_kept_shots_label_only_their_frames(make_rally):
    clip = make_rally(0, frames=400)
    _, known = clip_phase(clip)
    rng = np.random.default_rng(3)
    kept = kept_shot_mask(clip, known, 0.3, rng)
    assert not (kept & ~known).any()
    assert 0 < kept.sum() < known.sum()
    assert (kept_shot_mask(clip, known, 1.0, rng) == known).all()
    own = [c.frame for c in clip.contacts if c.own]
    # a shot is kept or dropped whole: all known frames sharing a nearest contact agree
    frames = np.flatnonzero(known)
    nearest = np.array([own[int(np.argmin([abs(f - o) for o in own]))] for f in frames])
    for o in own:
        values = kept[frames[nearest == o]]
        assert values.all() or not values.any()


def test_clip_features_align_with_frames(make_rally):
    clip = make_rally(1, frames=100)
    cf = clip_features(clip, 1.0, np.random.default_rng(0))
    theta, known = clip_phase(clip)
    assert cf.features.shape == (99, 288) and cf.phase.shape == (99, 2)
    assert (cf.known.numpy() == known[1:]).all()
    own = next(c.frame for c in clip.contacts if c.own)
    assert torch.allclose(cf.phase[own - 1], torch.tensor([0.0, -1.0]), atol=1e-6)  # theta = pi


def test_windows_never_cross_clips(make_rally):
    clips = [clip_features(make_rally(s, frames=30), 1.0, np.random.default_rng(0)) for s in range(3)]
    clips[1].valid[10] = False
    windows = Windows.of(clips, 11)
    # 29 frames per clip -> 19 windows each, minus the 11 of clip 1 that contain frame 10
    assert len(windows) == 19 * 3 - 11
    feats, _, _ = windows.batch(torch.arange(len(windows)))
    ends = torch.stack([c.features[-1] for c in clips])
    for w in feats:
        # no window holds the last frame of one clip followed by another frame
        hits = [(w[:-1] == e).all(-1).any() for e in ends]
        assert not any(hits)
    with pytest.raises(UserError):
        Windows.of(clips, 40)


def test_split_and_style_checks(make_rally, tmp_path):
    root = tmp_path / "d"
    write_dataset(root, (make_rally(s, frames=60) for s in range(5)))
    data = load_motion_data(load_dataset(root), 0.2, 0.5, 0, 11)
    assert len(data.train) == 4 and len(data.held_out) == 1
    assert data.held_out[0].labelled.sum() == data.held_out[0].known.sum()  # held out keeps every label
    assert data.style == "rh2" and data.fps == 30.0
    mixed = tmp_path / "m"
    write_dataset(mixed, [make_rally(0, frames=60), make_rally(1, frames=60, )])
    ds = load_dataset(mixed)
    ds.entries[1] = type(ds.entries[1])(**{**ds.entries[1].__dict__, "style": "lh2"})
    with pytest.raises(UserError, match="mixes player styles"):
        load_motion_data(ds, 0.2, 0.5, 0, 11)
    with pytest.raises(UserError, match="frames a training window"):
        load_motion_data(load_dataset(root), 0.2, 0.5, 0, 100)
