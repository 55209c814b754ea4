"""`tennislab rally`: two shipped controllers play rallies; the main job.

With no arguments it plays rallies between the shipped right-handed one-handed (near) and
left-handed two-handed (far) players on a hard court, 8 courts at once with 4 rallies each (the
ball machine feeds each rally's first ball to the near player), each player with both aims and
the swing planner, renders the rallies of the court with the most hits from the broadcast camera
to out/rally/rally.mp4 and prints the rally summary (lengths, who missed, how, what the planners
forecast).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Literal, Optional

import numpy as np
import torch

from tennislab.config import write_resolved_config
from tennislab.control.physics import DEFAULT_TRACKER
from tennislab.control.plan import PlanConfig
from tennislab.control.policy import Controller, shipped_policy
from tennislab.control.rally import Rally, RallyConfig
from tennislab.errors import UserError
from tennislab.io import write_json


@dataclasses.dataclass
class RallyArgs:
    near: str = "rh1"
    """near player: a shipped controller (rh1, rh2, lh2, or rh1_aim: rh1 refined to play with the
    face aim, the kinematic world's best) or a controller checkpoint path"""
    far: str = "lh2"
    """far player: a shipped controller (as for `near`; lh2_slice: lh2 refined on the slices a rally
    hands it, session 29) or a controller checkpoint path"""
    out: Path = Path("out/rally")
    """rally.mp4 and rally.npz (the rendered court's rallies), shots.npz (every rally), summary.json, report.md, config.json"""
    courts: int = 8
    """courts played at once"""
    points: int = 4
    """rallies per court, one after another (the ball machine feeds the next when one ends); the
    court with the most hits is rendered"""
    max_shots: int = 40
    max_seconds: float = 40.0
    surface: str = "hard"
    seed: int = 0
    camera: str = "broadcast"
    width: int = 640
    height: int = 360
    video: bool = True
    torch_threads: int = 1
    world: Literal["kinematic", "physics"] = "kinematic"
    """kinematic: each player is its MVAE pose; physics: the low-level tracker follows each pose in
    MuJoCo and the simulated bodies play"""
    tracker: Path = DEFAULT_TRACKER
    """the low-level policy of the physics world"""
    fall_distance_m: float = 0.5
    """physics world: a simulated player farther than this (mean over joints) from its pose has
    fallen and gets up on it; the summary counts these falls"""
    aim_face: Optional[bool] = True
    """both players turn the racket at contact so the return goes toward its target (beyond the
    paper: `tennislab.control.face.aim_faces`; on by default, with the reach: without them the
    shipped players return almost nothing into the court and no rally runs); False, the policies
    alone play; None, each as its controller was trained (`--aim-face` of `control refine`)"""
    reach_ball: Optional[bool] = True
    """both players move the racket head onto a ball they would just miss (beyond the paper:
    `tennislab.control.reach.reach_balls`; on by default); None, each as its controller was trained"""
    plan: PlanConfig = dataclasses.field(default_factory=lambda: PlanConfig(branches=8))
    """play-time swing planning (beyond the paper, `tennislab.control.plan`): each receiver replays
    the ball handed to it `--plan.branches` times (8 by default; 0 plays the policies alone, about
    5 times faster) and plays the best; in the physics world the replays start from its simulated
    body's state. On the default rallies it took the mean rally length from 0.5 to 1.1"""


def _controller(name: str) -> Controller:
    path = Path(name)
    if not path.suffix:
        path = shipped_policy(name)
        if not path.is_file():
            raise UserError(f"no shipped controller for style {name!r} (looked for {path})")
    return Controller.load(path)


def run(args: RallyArgs) -> dict:
    from tennislab.eval.metrics import summarize_rallies, write_report
    from tennislab.eval.protocol import save_shots

    torch.set_num_threads(args.torch_threads)
    started = time.perf_counter()
    near, far = (_controller(name).with_constraints(args.aim_face, args.reach_ball) for name in (args.near, args.far))
    rally = Rally(near, far, RallyConfig(rallies=args.courts, points=args.points, max_shots=args.max_shots, max_seconds=args.max_seconds,
                                         surface=args.surface, seed=args.seed, world=args.world, tracker=args.tracker,
                                         fall_distance_m=args.fall_distance_m, plan=args.plan))
    shots = rally.play()
    court = busiest_court(shots, args.courts, args.points)
    record = rally.record(court, shots)
    summary = {"near": near.style, "far": far.style, "world": args.world,
               "aim_face": {"near": near.task.character.constraints.aim_face, "far": far.task.character.constraints.aim_face},
               "reach_ball": {"near": near.task.character.constraints.reach_ball, "far": far.task.character.constraints.reach_ball},
               "rallies": summarize_rallies(shots)}
    if rally.planners:
        summary["plan"] = {side: p.tally.summary(args.plan) for side, p in zip(("near", "far"), rally.planners)}
    if rally.bodies:
        summary["falls"] = {"near": rally.bodies[0].falls, "far": rally.bodies[1].falls}
    args.out.mkdir(parents=True, exist_ok=True)
    record.save(args.out / "rally.npz")
    save_shots(shots, args.out / "shots.npz")
    if args.video:
        from tennislab.eval.render import render_record
        from tennislab.viz.render import RenderConfig

        render_record(record, args.out / "rally.mp4", camera=args.camera,
                      config=RenderConfig(width=args.width, height=args.height, shadows=False))
    summary["wall_s"] = round(time.perf_counter() - started, 1)
    write_json(args.out / "summary.json", summary)
    write_report({"rallies": summary["rallies"]}, args.out / "report.md", title=f"Rallies: {near.style} (near) vs {far.style} (far)")
    write_resolved_config(args, args.out)
    summary["rendered_court"] = court
    print(_describe(summary, record.shots, args.out))
    return summary


def busiest_court(shots, courts: int, points: int) -> int:
    """The court whose rallies had the most hits (the most shots on a tie; the first on a tie of
    both): the one worth watching."""
    court = shots["session"] // points
    hits = np.bincount(court[shots["hit"]], minlength=courts)
    played = np.bincount(court, minlength=courts)
    return int(np.lexsort((np.arange(courts), -played[:courts], -hits[:courts]))[0])


def _describe(summary: dict, first: "object", out: Path) -> str:
    r = summary["rallies"]
    lines = [f"{summary['near']} (near) vs {summary['far']} (far): {r.get('rallies')} rallies"]
    for key in ("mean", "median", "max"):
        if key in r.get("length", {}):
            lines.append(f"  rally length {key}: {r['length'][key]}")
    hits = int(first["hit"].sum())
    if "falls" in summary:
        lines.append(f"  falls (got up on their pose): near {summary['falls']['near']}, far {summary['falls']['far']}")
    for side, plan in summary.get("plan", {}).items():
        rates = [f"{plan[key]:.2f}" if plan[key] is not None else "-" for key in ("forecast_hit_rate", "forecast_in_rate")]
        lines.append(f"  {side} planned {plan['planned_balls']} balls ({plan['branches']} replays each): forecast hit {rates[0]}, in {rates[1]}")
    lines.append(f"  rendered court {summary['rendered_court']}: {len(first)} balls, {hits} hit, {int(first['bounce_in'].sum())} in")
    lines.append(f"  wrote {out}/ in {summary['wall_s']} s")
    return "\n".join(lines)
