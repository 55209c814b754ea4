"""Re-make the README picture: a generated rh1 forehand (backswing, contact, follow-through).

    .venv/bin/tennislab motion generate --style rh1 --minutes 0.5 --out /tmp/gen
    .venv/bin/python docs/img/make_pictures.py /tmp/gen
"""

import dataclasses
import sys

import numpy as np
from PIL import Image

from tennislab.humanoid.builder import HumanoidConfig
from tennislab.motion.commands import clip_qpos
from tennislab.motion.dataset import load_dataset
from tennislab.sim.world import build_world
from tennislab.viz.cameras import orbit_camera
from tennislab.viz.render import FrameStates, RenderConfig, render_frames

clip = load_dataset(sys.argv[1]).clip(0)
contact = next(c for c in clip.contacts if c.own and c.stroke == "forehand")
player = dataclasses.replace(
    HumanoidConfig(shape=clip.shape, handedness=clip.handedness, backhand=clip.backhand), grip=clip.meta["grip"]
)
model, layouts = build_world([player])
frames = [contact.frame + d for d in (-11, -5, 0, 5)]
ball = np.tile([0.0, 0.0, -1.0], (len(frames), 1, 1))
ball[2, 0] = contact.position
x, y = clip.root_pos[contact.frame, :2]
camera = orbit_camera(target=(x, y + 0.3, 1.0), distance=5.5, azimuth_deg=-60.0, elevation_deg=-8.0)
states = FrameStates(qpos=clip_qpos(clip, model, layouts[0])[frames], mocap_pos=ball)
images = render_frames(model, states, camera, RenderConfig(width=480, height=400, progress=False), video=False)
Image.fromarray(np.concatenate(list(images), axis=1)).save("docs/img/forehand.png")
