"""What are a physics rally's falls: bodies on the ground, or bodies left behind by their pose? (issue 9)

Plays `tennislab rally` with the arguments given (add `--world physics`) and, at each fall the
rally counts (`SimulatedBody.fall_distance_m`), notes the simulated root's height against the
pose's, the root's gap to the pose's across the court and how fast the pose's root moved in that
frame, just before the body is put back on its pose (the planners' replays are not watched). Writes OUT_falls.json beside the rally's
folder and prints a summary per player.

Usage: .venv/bin/python scripts/rally_falls.py --world physics --no-video --out runs/falls [rally arguments]
About as long as the rally itself (7 min on 2 cores for the default physics rally with 8 replays).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import torch

from tennislab import cli
from tennislab.control.physics import SimulatedBody
from tennislab.control.rally import Rally

step, rally_init = SimulatedBody.step, Rally.__init__


def _watched_step(body: SimulatedBody, target, lead=None):
    """`SimulatedBody.step` with the fall test done here, so the fallen frame can be looked at first."""
    player = getattr(body, "player", None)  # a rally's player, not one of its planners' replays
    distance = body.fall_distance_m
    if player is None:
        return step(body, target, lead)
    body.fall_distance_m = None
    try:
        frame = step(body, target, lead)
    finally:
        body.fall_distance_m = distance
    last = getattr(body, "last_target_root", None)
    body.last_target_root = target.root_pos.clone()
    fallen = body.left_behind(target)
    for world in np.flatnonzero(fallen):
        FALLS.append({"player": ("near", "far")[player], "court": int(world),
                      "root_drop_m": float(target.root_pos[world, 2] - frame.root_pos[world, 2]),
                      "root_gap_m": float((frame.root_pos[world, :2] - target.root_pos[world, :2]).norm()),
                      "pose_root_speed_m_s": float("nan") if last is None else
                      float((target.root_pos[world, :2] - last[world, :2]).norm() * body.character.fps)})
    body.falls += int(fallen.sum())
    if fallen.any():
        body.reset(fallen)
    return body.frame


def _marked_init(rally: Rally, *args, **kwargs) -> None:
    rally_init(rally, *args, **kwargs)
    for player, body in enumerate(rally.bodies):
        body.player = player


FALLS: list[dict] = []


def main() -> int:
    argv = sys.argv[1:]
    if "--out" not in argv:
        print("rally_falls: give --out DIR", file=sys.stderr)
        return 2
    out = Path(argv[argv.index("--out") + 1])
    SimulatedBody.step, Rally.__init__ = _watched_step, _marked_init
    code = cli.main(["rally", *argv])
    if code:
        return code
    out.parent.mkdir(parents=True, exist_ok=True)
    Path(f"{out}_falls.json").write_text(json.dumps(FALLS, indent=1) + "\n")
    for side in ("near", "far"):
        mine = [f for f in FALLS if f["player"] == side]
        print(f"{side}: {len(mine)} falls")
        for key in ("root_drop_m", "root_gap_m", "pose_root_speed_m_s") if mine else ():
            values = torch.tensor([f[key] for f in mine])
            print(f"  {key}: min {values.min():.2f}, median {values.nanmedian():.2f}, max {values.max():.2f}")
    print(f"written to {out}_falls.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
