import numpy as np
import pytest

from tennislab.motion.clip import Contact
from tennislab.motion.phase import clip_phase, phase_features, phase_labels


def test_phase_is_pi_at_own_contact_and_linear_to_the_opponents():
    theta, known = phase_labels(21, [Contact(0, own=False), Contact(10, own=True), Contact(20, own=False)], fps=30)
    assert known.all()
    np.testing.assert_allclose(theta[:10], np.pi * np.arange(10) / 10)
    assert theta[10] == pytest.approx(np.pi)
    np.testing.assert_allclose(theta[15], 1.5 * np.pi)
    assert theta[20] == pytest.approx(0.0)  # 2 pi wraps to 0


def test_consecutive_own_contacts_span_one_cycle_when_alternating():
    contacts = [Contact(5, own=True), Contact(25, own=True)]
    theta, known = phase_labels(40, contacts, fps=30)
    assert not known[:5].any() and not known[26:].any() and known[5:26].all()
    assert theta[15] == pytest.approx(0.0)  # opponent's unlabelled hit halfway
    assert theta[10] == pytest.approx(1.5 * np.pi)
    assert theta[20] == pytest.approx(0.5 * np.pi)
    _, strict = phase_labels(40, contacts, fps=30, assume_alternating=False)
    assert strict.sum() == 2  # only the two labelled frames


def test_long_gaps_and_unsorted_labels():
    theta, known = phase_labels(200, [Contact(150, own=True), Contact(10, own=False)], fps=30, max_gap_s=2.0)
    assert known.sum() == 2 and theta[150] == pytest.approx(np.pi) and theta[10] == 0.0
    theta, known = phase_labels(30, [Contact(20, own=False), Contact(10, own=True)], fps=30)
    assert known[10:21].all() and theta[15] == pytest.approx(1.5 * np.pi)
    with pytest.raises(ValueError, match="share a frame"):
        phase_labels(30, [Contact(3), Contact(3, own=False)], fps=30)


def test_clip_phase_uses_the_clip_labels(make_clip):
    clip = make_clip(frames=40)  # own forehand at 5, opponent's hit at 20
    theta, known = clip_phase(clip)
    assert known[5:21].all() and not known[21:].any()
    assert theta[5] == pytest.approx(np.pi) and theta[12] == pytest.approx(np.pi * (1 + 7 / 15))


def test_phase_features_are_continuous_across_the_wrap():
    f = phase_features(np.array([2 * np.pi - 1e-6, 0.0]))
    np.testing.assert_allclose(f[0], f[1], atol=1e-5)
