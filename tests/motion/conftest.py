import numpy as np
import pytest

from tennislab.humanoid.skeleton import NUM_JOINTS
from tennislab.motion.clip import Contact, MotionClip


def random_clip(seed: int = 0, frames: int = 40, **kw) -> MotionClip:
    """A clip with random (unit) joint rotations, a wandering root and a few labelled contacts."""
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(frames, NUM_JOINTS, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    q[..., 0] = np.abs(q[..., 0])
    root = np.cumsum(rng.normal(scale=0.02, size=(frames, 3)), axis=0) + [0.0, -11.0, 0.95]
    contacts = [Contact(frame=5, own=True, stroke="forehand", position=(0.5, -11.0, 1.0)), Contact(frame=20, own=False)]
    return MotionClip(fps=30.0, root_pos=root, rotations=q, contacts=[c for c in contacts if c.frame < frames], **kw)


@pytest.fixture
def make_clip():
    return random_clip
