"""How precisely must a policy reproduce aimed demonstrations? (issue 9's measurement)

Replays a few minutes of generated rallies through a style's MVAE, aims every contact with
`tennislab.control.aiming.search`, then measures:
- the aimed in-rate when Gaussian noise of each size is added to the chosen correction offsets;
- the in-rate when every contact is met a frame early or late;
- how fast the racket head moves and how far its face turns over the contact step.

Usage: .venv/bin/python scripts/aim_sensitivity.py [--style rh1] [--embedding MVAE] [--minutes 4] [--seed 0] [--swings keyed]
(--embedding: default, the style's shipped MVAE; --swings: the generator's swings it was trained on)
Prints one JSON object. About 2 minutes on one core for 4 minutes of rallies.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from tennislab.control.aiming import AimRules, search
from tennislab.control.character import KinematicCharacter
from tennislab.control.demos import PretrainArgs, contact_outcomes, demonstrations
from tennislab.control.train import embedding_path
from tennislab.embedding.rollout import MotionEmbedding
from tennislab.kinematics.rotations import quat_apply


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--style", default="rh1")
    parser.add_argument("--embedding", type=Path, default=None)
    parser.add_argument("--minutes", type=float, default=4.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--swings", default="keyed", choices=("keyed", "aimed"), help="the generator's swings the MVAE was trained on")
    opts = parser.parse_args()
    torch.set_num_threads(1)
    embedding = MotionEmbedding.load(opts.embedding or embedding_path(opts.style))
    args = PretrainArgs(out=Path("unused"), style=opts.style, minutes=opts.minutes, seed=opts.seed, swings=opts.swings, progress_bar=False)
    demos = demonstrations(embedding, args)
    clips, task, expert, balls = demos.clips, demos.task, demos.expert, demos.balls
    rules = AimRules()

    def evaluate(clip_rows, contacts, offsets):
        return contact_outcomes(embedding, task, expert, clip_rows, contacts, offsets, balls, rules.window)

    choice = search(evaluate, expert.contacts, expert.actions.shape[1], task, rules, np.random.default_rng(opts.seed), progress=False)
    every = np.arange(len(clips))
    rng = np.random.default_rng(1)
    noise = {}
    for sigma in (0.0, 0.03, 0.1, 0.2):
        rates = [np.concatenate(evaluate(every, choice.contacts, [o + sigma * rng.standard_normal(o.shape) for o in choice.offsets])[0]).mean()
                 for _ in range(3)]
        noise[str(sigma)] = float(np.mean(rates))
    timing = {str(dt): float(np.concatenate(evaluate(every, [[k + dt for k in ks] for ks in choice.contacts], choice.offsets)[0]).mean())
              for dt in (-1, 1)}
    # The clip's own swing over each contact step (frames k-1 -> k of the replay).
    root, rotations = expert.root, expert.rotations
    character = KinematicCharacter(embedding, 1, task.character)
    pairs = [(b, k) for b, ks in enumerate(expert.contacts) for k in ks]
    rows = torch.tensor([b for b, _ in pairs])
    turn, speed = [], []
    for lag in (1, 0):
        frames = torch.tensor([k - lag for _, k in pairs])
        head = character.body_frame(root[rows, frames], rotations[rows, frames], torch.zeros(len(rows)), None)
        turn.append(quat_apply(head.racket_quat, torch.tensor([0.0, 0.0, 1.0]).expand(len(rows), 3)))
        speed.append(head.racket_centre)
    angle = torch.rad2deg(torch.arccos((turn[0] * turn[1]).sum(-1).clamp(-1, 1))).numpy()
    head_speed = ((speed[1] - speed[0]).norm(dim=-1) * embedding.fps).numpy()
    print(json.dumps({
        "style": opts.style, "embedding": str(opts.embedding or embedding_path(opts.style)), "swings": opts.swings, "minutes": opts.minutes,
        "seed": opts.seed, "contacts": len(pairs), "aim": choice.stats(),
        "in_rate_with_offset_noise_rad": noise, "in_rate_with_timing_error_frames": timing,
        "face_turn_deg_per_frame": {"p10": float(np.percentile(angle, 10)), "median": float(np.median(angle)), "p90": float(np.percentile(angle, 90))},
        "head_speed_m_s": {"p10": float(np.percentile(head_speed, 10)), "median": float(np.median(head_speed)), "p90": float(np.percentile(head_speed, 90))},
    }, indent=1))


if __name__ == "__main__":
    main()
