"""retime_contacts: the corrected motion's contacts follow the simulated swing's lag."""

import dataclasses

import numpy as np
import pytest

from tennislab.imitation.correct import racket_at_contacts, retime_contacts
from tennislab.motion.generator import generate_clips


@pytest.fixture(scope="module")
def swing():
    """A generated return point of aimed swings (its contacts placed where the head meets the ball)."""
    clips = [c for c in generate_clips("rh1", 0.5, 5, swings="aimed") if "_return_" in c.meta.get("name", "")]
    return max(clips, key=lambda c: sum(k.own for k in c.contacts))


def delayed(clip, frames: int):
    """The clip with its motion `frames` later (the first pose held), contacts where they were."""
    order = np.r_[np.zeros(frames, int), np.arange(clip.num_frames - frames)]
    return dataclasses.replace(clip, root_pos=clip.root_pos[order], rotations=clip.rotations[order], valid=clip.valid.copy())


def own_swings(clip):
    return [c for c in clip.contacts if c.own]


def test_a_swing_played_two_frames_late_moves_its_contacts_two_frames_onto_the_same_meeting_point(swing):
    late = delayed(swing, 2)
    retimed, lags = retime_contacts(swing, late)
    assert own_swings(swing) and lags == [2] * len(lags) and len(lags) == len(own_swings(swing))
    for before, after in zip(own_swings(swing), own_swings(retimed)):
        assert after.frame == before.frame + 2 and after.stroke == before.stroke
        assert np.allclose(after.position, before.position, atol=1e-6), "the head meets the ball where the reference's did"
    assert [c.frame for c in retimed.contacts if not c.own] == [c.frame for c in swing.contacts if not c.own]


def test_a_swing_on_time_keeps_its_contacts_and_a_move_onto_an_invalid_frame_is_not_made(swing):
    same, lags = retime_contacts(swing, swing)
    assert lags and set(lags) == {0} and same.contacts == swing.contacts
    late = delayed(swing, 2)
    first = own_swings(swing)[0].frame
    late.valid[first + 1] = False
    retimed, lags = retime_contacts(swing, late)
    assert own_swings(retimed)[0].frame == first and lags[0] == 0
    assert own_swings(retimed)[1].frame == own_swings(swing)[1].frame + 2


def test_the_racket_at_contacts_is_on_the_reference_when_on_time_and_off_it_and_falling_when_late(swing):
    on_time = racket_at_contacts(swing, swing)
    assert len(on_time) == len(own_swings(swing)) and np.allclose(on_time[:, 0], 0.0)
    assert np.allclose(on_time[:, 1], on_time[:, 2]) and (on_time[:, 1] > 0).all(), "aimed swings rise through the ball"
    late = racket_at_contacts(swing, delayed(swing, 2))
    assert (late[:, 0] > 0.3).all(), "two frames late the head is a swing's stride from the meeting point"
    assert np.allclose(late[:, 1], on_time[:, 1]) and (late[:, 2] < late[:, 1]).all()
    gap = delayed(swing, 0)
    gap.valid[own_swings(swing)[0].frame - 1] = False
    assert len(racket_at_contacts(swing, gap)) == len(own_swings(swing)) - 1, "a contact whose step is invalid is left out"
