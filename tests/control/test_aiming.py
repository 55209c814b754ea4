import numpy as np
import pytest
import torch

from tennislab.control.aiming import AimRules, candidate_grid, offset_actions, search
from tennislab.control.env import stage_task

RULES = AimRules(timing_frames=(-1, 0, 1), wrist_rad=(-0.3, 0.0, 0.3), elbow_rad=(0.0,), batch=7)


def test_the_grid_starts_with_the_own_swing_and_holds_every_candidate_once():
    timing, offsets = candidate_grid(RULES)
    assert timing[0] == 0 and not offsets[0].any()
    assert len(timing) == 3 * 3 * 3
    assert len({(t, *o) for t, o in zip(timing, offsets)}) == len(timing)


def test_offsets_go_onto_the_corrections_over_the_window_only():
    actions = torch.zeros(1, 20, 5)
    out = offset_actions(actions, [[10]], [np.array([[1.0, -2.0, 0.5]])], (0.25, 0.75, 1.0, 1.0, 0.75, 0.25), latent_dim=2)
    assert not out[..., :2].any(), "latents are untouched"
    np.testing.assert_allclose(out[0, 6:12, 2].numpy(), [0.25, 0.75, 1.0, 1.0, 0.75, 0.25])
    np.testing.assert_allclose(out[0, 8, 2:].numpy(), [1.0, -2.0, 0.5])
    assert not out[0, :6].any() and not out[0, 12:].any()
    assert not actions.any(), "the input is not modified"
    clipped = offset_actions(actions, [[19]], [np.ones((1, 3))], (0.25, 0.75, 1.0, 1.0, 0.75, 0.25), latent_dim=2)
    assert clipped[0, 15:, 2].tolist() == [0.25, 0.75, 1.0, 1.0, 0.75]


def test_search_keeps_per_contact_the_cheapest_candidate_that_lands_near_its_target():
    """A fake court: a contact lands in only when its first wrist offset is +0.3 and it was met a
    frame late (clip 0's first contact) or with no change at all (the others)."""
    task = stage_task(3)
    contacts = [[40, 100], [60]]
    calls = []

    def evaluate(clips, moved, offsets):
        calls.append(len(clips))
        landed, landing = [], []
        for b, ks, off in zip(clips, moved, offsets):
            ok = []
            for j, k in enumerate(ks):
                if b == 0 and j == 0:
                    ok.append(k == 41 and off[j][0] == 0.3)
                else:
                    ok.append(k == contacts[b][j] and not off[j].any())
            landed.append(np.array(ok))
            landing.append(np.where(np.array(ok)[:, None], [[0.0, 10.0]], np.nan))
        return landed, landing

    choice = search(evaluate, contacts, steps=200, task=task, rules=RULES, rng=np.random.default_rng(0), progress=False)
    assert sum(calls) == 27 * 2 and max(calls) <= RULES.batch
    assert choice.contacts == [[41, 100], [60]]
    np.testing.assert_allclose(choice.offsets[0][0], [0.3, 0.0, 0.0])
    assert not choice.offsets[0][1].any() and not choice.offsets[1].any()
    stats = choice.stats()
    assert stats["aimed_in"] == 1.0 and stats["own_swing_in"] == pytest.approx(2 / 3)
    assert stats["retimed"] == pytest.approx(1 / 3)


def test_a_contact_retimed_out_of_the_demonstration_keeps_its_frame():
    seen = []

    def evaluate(clips, moved, offsets):
        seen.extend(k for ks in moved for k in ks)
        return [np.zeros(len(ks), bool) for ks in moved], [np.full((len(ks), 2), np.nan) for ks in moved]

    choice = search(evaluate, [[3]], steps=4, task=stage_task(3), rules=RULES, rng=np.random.default_rng(0), progress=False)
    assert set(seen) == {3}, "frame 2 would leave no step before the contact, frame 4 none after"
    assert choice.contacts == [[3]] and not choice.lands_in[0].any()
