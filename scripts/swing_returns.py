"""Where do the generated swings send a typical ball? (issue 9's measurement of the motion library)

For every groundstroke contact of a few minutes of generated rallies, a ball of the launcher's
typical state at hitting height (rising from its bounce at 13 m/s, tennislab.motion.generator.aim)
is moved to meet the racket head halfway through the control step that ends on the contact frame,
as the controller's demonstrations meet it (tennislab.control.demos.meeting_balls); then, as
`in_with_launcher_balls`, a ball of a velocity drawn from the launcher's own balls there. The head
sweeps between the two frames' poses as in the tennis environment (physics.racket.swept_racket_hit,
the racket's effective head mass); the return is flown to its first bounce. Also reports the head
speed, the angle between its path and the face normal, and how far the face turns per frame.

`--dataset DIR` measures a motion dataset's own contacts instead, e.g. the library corrected by
the low-level tracker (`tennislab imitate correct`), whose swing lags the reference's where it is
fastest. `by_frame_offset` meets the same balls on the step that ends `offset` frames after each
labelled contact: whether another frame of the swing would have sent them in.

Usage: .venv/bin/python scripts/swing_returns.py [--style rh1] [--minutes 4] [--seed 0] [--swings keyed|aimed] [--dataset DIR] [--offsets -2 -1 0 1 2 3 4]
Prints one JSON object. About half a minute on one core.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

from tennislab.control.env import launch_tracks
from tennislab.humanoid.racket import RacketConfig
from tennislab.kinematics.rotations import quat_apply
from tennislab.motion.dataset import load_dataset, style_code
from tennislab.motion.generator import generate_clips
from tennislab.motion.generator.aim import NOMINAL_INCOMING, meet_midstep, racket_track
from tennislab.motion.generator.library import GRIPS
from tennislab.physics.ball import BallParams
from tennislab.physics.forecast import forecast_shot
from tennislab.physics.launcher import LaunchConfig, sample_launches
from tennislab.sim.world import ball_flight


def _quantiles(x: np.ndarray) -> dict:
    return {"p10": float(np.percentile(x, 10)), "median": float(np.median(x)), "p90": float(np.percentile(x, 90))}


def launcher_velocities(n: int, flight, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) velocities of launcher balls (physics.launcher, default distribution) where they first
    rise through a hitting height (0.7-1.1 m) after their bounce."""
    launches = sample_launches(4 * n, rng, LaunchConfig(), flight)
    track = launch_tracks(launches, flight, 120.0, 3.0, 1)
    velocity = np.gradient(track, 1.0 / 120.0, axis=1)
    after = np.arange(track.shape[1])[None] > (launches.bounce_time * 120.0)[:, None] + 2
    heights = rng.uniform(0.7, 1.1, len(track))
    rising = after & (track[..., 2] >= heights[:, None]) & (velocity[..., 2] > 0)
    first = rising.argmax(1)
    found = rising.any(1)
    picked = velocity[np.arange(len(track)), first][found]
    return picked[rng.choice(len(picked), n)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--style", default="rh1")
    parser.add_argument("--minutes", type=float, default=4.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--swings", default="keyed", choices=("keyed", "aimed"))
    parser.add_argument("--dataset", default=None, help="measure this motion dataset's contacts instead of generated ones")
    parser.add_argument("--offsets", type=int, nargs="+", default=[-2, -1, 0, 1, 2, 3, 4])
    opts = parser.parse_args()
    torch.set_num_threads(1)
    params, racket = BallParams(), RacketConfig()
    flight, fps = ball_flight("hard", 120), 30.0
    offsets = np.array(sorted(set(opts.offsets) | {0}))
    clips = (load_dataset(opts.dataset).clips() if opts.dataset else generate_clips(opts.style, opts.minutes, opts.seed, swings=opts.swings))
    tracks, strokes, source = [], [], {"dataset": opts.dataset} if opts.dataset else {"style": opts.style, "minutes": opts.minutes,
                                                                                          "seed": opts.seed, "swings": opts.swings}
    for clip in clips:
        centre, quat = racket_track(clip, GRIPS[style_code(clip.handedness, clip.backhand)], racket)
        for c in clip.contacts:
            # Frames contact - 2 .. contact + 1 for the step and its neighbours, at every offset.
            frames = c.frame + offsets[:, None] + np.arange(-2, 2)
            if c.own and c.stroke != "serve" and frames.min() >= 0 and frames.max() < len(centre):
                tracks.append((centre[frames], quat[frames]))
                strokes.append(c.stroke)
    if not tracks:
        raise SystemExit("no groundstroke contacts to measure")
    centres, quats = (np.array(a) for a in zip(*tracks))  # (n, offsets, 4, 3 / 4)
    zero = int(np.flatnonzero(offsets == 0)[0])
    cm, c0, c1, cp = (centres[:, zero, i] for i in range(4))
    qm, q0, q1, qp = (quats[:, zero, i] for i in range(4))
    n = len(c0)
    dt = 1.0 / fps

    def play(k: int, vin: np.ndarray):
        """The balls `vin` (n, 3) met on the step ending `offsets[k]` frames after each contact, and their returns."""
        hit = meet_midstep(centres[:, k, 1], quats[:, k, 1], centres[:, k, 2], quats[:, k, 2], vin, dt, racket, params)
        return hit, forecast_shot(hit.pos, hit.vel, hit.spin, flight, target_side=1)

    launcher = launcher_velocities(n, flight, np.random.default_rng(opts.seed))
    nominal = [play(k, np.tile(NOMINAL_INCOMING, (n, 1))) for k in range(len(offsets))]
    varied_all = [play(k, launcher) for k in range(len(offsets))]
    (hit, shot), (varied_hit, varied) = nominal[zero], varied_all[zero]
    nominal_in = np.stack([h.hit & f.lands_in for h, f in nominal], 1)
    launcher_in = np.stack([h.hit & f.lands_in for h, f in varied_all], 1)
    step_speed = np.linalg.norm(centres[:, :, 2] - centres[:, :, 1], axis=-1) * fps
    normal = lambda q: quat_apply(torch.as_tensor(q), torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64).expand(len(q), 3)).numpy()  # noqa: E731
    n0, n1 = normal(q0), normal(q1)
    path = (c1 - c0) / np.linalg.norm(c1 - c0, axis=1, keepdims=True)
    mid_n = n0 + n1 * np.sign((n0 * n1).sum(1, keepdims=True))
    mid_n /= np.linalg.norm(mid_n, axis=1, keepdims=True)
    path_to_face = np.degrees(np.arccos(np.abs((path * mid_n).sum(1)).clip(0, 1)))
    turn = lambda a, b: np.degrees(np.arccos(np.abs((a * b).sum(1)).clip(0, 1)))  # noqa: E731
    speed = np.linalg.norm(hit.vel, axis=1)
    print(json.dumps({
        **source, "contacts": n,
        "strokes": {s: strokes.count(s) for s in sorted(set(strokes))},
        "incoming_m_s": NOMINAL_INCOMING.tolist(),
        "launcher_incoming_m_s": {axis: _quantiles(launcher[:, k]) for k, axis in enumerate("xyz")},
        "met": float(hit.hit.mean()),
        "in": float((hit.hit & shot.lands_in).mean()),
        "in_by_stroke": {s: float((hit.hit & shot.lands_in)[np.array(strokes) == s].mean()) for s in sorted(set(strokes))},
        "cleared_net": float((hit.hit & shot.clears_net).mean()),
        "in_with_launcher_balls": float((varied_hit.hit & varied.lands_in).mean()),
        "return_speed_m_s": _quantiles(speed[hit.hit]),
        "return_elevation_deg": _quantiles(np.degrees(np.arcsin(hit.vel[hit.hit, 2] / speed[hit.hit]))),
        "bounce_y_m": _quantiles(shot.bounce_pos[hit.hit & shot.bounced, 1]),
        "head_speed_m_s": _quantiles(np.linalg.norm(c1 - c0, axis=1) * fps),
        "path_to_face_normal_deg": _quantiles(path_to_face),
        "face_turn_deg_per_frame": {"before": _quantiles(turn(normal(qm), n0)), "contact_step": _quantiles(turn(n0, n1)),
                                    "after": _quantiles(turn(n1, normal(qp)))},
        "by_frame_offset": {int(o): {"in": float(nominal_in[:, k].mean()), "in_with_launcher_balls": float(launcher_in[:, k].mean()),
                                     "head_speed_m_s": float(np.median(step_speed[:, k])),
                                     "fastest_step": float((step_speed.argmax(1) == k).mean())} for k, o in enumerate(offsets)},
        "in_at_some_offset": float(nominal_in.any(1).mean()),
    }, indent=1))


if __name__ == "__main__":
    main()
