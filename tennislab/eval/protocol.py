"""`tennislab eval CKPT`: the paper's evaluation protocol (9.2) and analyses (9.5).

Every session starts the player at the centre of the baseline in a ready pose and sends it 15
consecutive random balls from the launcher (2-2.5 s apart), each with a random target over the
far court (stage 3's distribution) and a wanted spin. Sessions run batched, one per environment;
the shot table of all of them gives hit rate, bounce-in rate and bounce error per session and
their quantiles; the kept sessions' motion gives jitter and foot sliding.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Literal, Optional

import numpy as np
import torch
import tyro
from tqdm import tqdm

from tennislab.config import write_resolved_config
from tennislab.control.env import TennisEnv
from tennislab.control.physics import require_tracker
from tennislab.control.plan import PlanConfig, PlanTally, SwingPlanner, play_planned
from tennislab.control.policy import Controller
from tennislab.errors import UserError
from tennislab.eval.record import SHOT_COLUMNS, MatchRecord, ShotTable
from tennislab.io import write_json, write_npz
from tennislab.motion.dataset import check_dataset_output, write_dataset
from tennislab.physics.launcher import LAUNCHERS, LauncherName, LaunchConfig


@dataclasses.dataclass
class EvalArgs:
    checkpoint: tyro.conf.Positional[Path]
    """a high-level controller checkpoint (models/control/STYLE/policy.pt or a run's latest.pt)"""
    out: Path = Path("out/eval")
    """metrics.json, report.md, shots.npz, session records, plots"""
    sessions: int = 256
    """the paper used 10,000"""
    balls: int = 15
    batch: int = 256
    """sessions simulated at once"""
    seed: int = 2023
    world: Literal["kinematic", "physics"] = "kinematic"
    """kinematic: the MVAE pose plays; physics: the low-level policy tracks it in MuJoCo"""
    tracker: Path = Path("models/imitation/policy.pt")
    """the low-level policy of the physics world"""
    records: int = 1
    """sessions kept as match records (session_<i>.npz), for renders and the viewer"""
    video: bool = False
    """also render the kept sessions to MP4 (broadcast camera)"""
    analyses: bool = True
    """the paper 9.5 plots (worth it from a few thousand shots)"""
    motion_out: Optional[Path] = None
    """also write the player's motion in the kept sessions (--records of them) as a motion dataset:
    what this controller asks a low-level tracker to follow (`tennislab imitate train` / `correct` it)"""
    aim_face: Optional[bool] = None
    """turn the racket at contact so the return goes toward its target (beyond the paper:
    `tennislab.control.face.aim_faces`); off, the policy alone plays; unset, as the controller
    was trained (`--aim-face` of `control refine`)"""
    reach_ball: Optional[bool] = None
    """move the racket head onto a ball it would just miss (beyond the paper:
    `tennislab.control.reach.reach_balls`); unset, as the controller was trained"""
    launcher: LauncherName = "paper"
    """paper: the protocol's balls; rally: the rally-like ones of `physics.launcher.RALLY_LAUNCH`
    (slower, half of them backspin, some short: what a rally hands a player); slice: backspin only,
    `SLICE_LAUNCH`, what the main job's near player hands the far one"""
    plan: PlanConfig = dataclasses.field(default_factory=PlanConfig)
    """play-time swing planning (beyond the paper, `tennislab.control.plan`): `--plan.branches K`
    replays each ball's approach K times and plays the best (in the physics world from the simulated
    body's state); off by default, so the figures are the policy's own"""
    torch_threads: int = 1

    def __post_init__(self) -> None:
        if self.sessions < 1 or self.balls < 1 or self.batch < 1 or self.records < 0:
            raise UserError("sessions, balls and batch must be positive and records >= 0")
        if self.motion_out is not None:
            if self.records < 1:
                raise UserError("--motion-out writes the kept sessions: give --records 1 or more")
            check_dataset_output(self.motion_out)


def session_frames(controller: Controller, balls: int) -> int:
    """Frames one session lasts: the last ball's launch plus time for its return to land."""
    task = controller.task
    seconds = task.first_launch_s[1] + (balls - 1) * task.launch.interval_s[1] + task.rules.max_incoming_s + 1.5
    return int(math.ceil(seconds * controller.embedding.fps))


def protocol_task(controller: Controller, num_envs: int, balls: int, seed: int, world: str = "kinematic",
                  tracker: Path = Path("models/imitation/policy.pt"), launch: LaunchConfig = LAUNCHERS["paper"]):
    """The training task turned into evaluation sessions: stage 3 targets, 15 balls from `launch`
    (the paper's launcher, whatever the controller was trained on), the player in a ready pose
    where it stood in the MVAE's data (behind the centre of the baseline), no serves."""
    return dataclasses.replace(
        controller.task, stage=3, num_envs=num_envs, max_balls=balls, episode_frames=session_frames(controller, balls), launch=launch,
        start_x=(0.0, 0.0), start_y=(0.0, 0.0), stagger_episodes=False, terminate_on_fall=False, seed=seed,
        world=world, tracker=str(tracker), serve_fraction=0.0,
    )


def run_sessions(controller: Controller, sessions: int, balls: int = 15, batch: int = 256, seed: int = 2023,
                 keep: int = 1, progress: bool = True, world: str = "kinematic",
                 tracker: Path = Path("models/imitation/policy.pt"), launch: LaunchConfig = LAUNCHERS["paper"],
                 plan: PlanConfig = PlanConfig(), tally: PlanTally | None = None) -> tuple[ShotTable, list[MatchRecord]]:
    """Play `sessions` protocol sessions (balls from `launch`); the shot table of all and the first
    `keep` as records. With `plan` on, a `SwingPlanner` plays (its forecasts counted in `tally`)."""
    tables, records = [], []
    bar = tqdm(total=sessions, desc="sessions", unit="session", disable=not progress, dynamic_ncols=True)
    done = 0
    while done < sessions:
        n = min(batch, sessions - done)
        env = TennisEnv(controller.embedding, protocol_task(controller, n, balls, seed + done, world, tracker, launch))
        kept = min(keep - len(records), n)
        if kept > 0:
            env.start_recording()
        if plan.on:
            play_planned(env, SwingPlanner(controller, env.cfg, plan, tally))
        else:
            obs = env.observe()
            for _ in range(env.max_episode_length):
                obs, *_ = env.step(controller.act(obs))
        shots = env.balls.take_finished()
        shots = shots.select(shots["session"] < n)
        for i in range(max(kept, 0)):
            records.append(env.recorded(i, shots.select(shots["session"] == i), controller.style))
        shots.columns["session"] += done
        tables.append(shots)
        done += n
        bar.update(n)
    bar.close()
    return ShotTable.concatenate(tables), records


def save_shots(shots: ShotTable, path: Path) -> None:
    write_npz(path, **shots.columns)


def load_shots(path: Path) -> ShotTable:
    if not path.is_file():
        raise UserError(f"shot table not found: {path}")
    with np.load(path, allow_pickle=False) as data:
        return ShotTable({k: data[k] for k in SHOT_COLUMNS})


def run(args: EvalArgs) -> dict:
    from tennislab.eval.analysis import write_analyses
    from tennislab.eval.metrics import motion_quality, summarize_sessions, write_report

    torch.set_num_threads(args.torch_threads)
    controller = Controller.load(args.checkpoint).with_constraints(args.aim_face, args.reach_ball)
    if args.world == "physics":
        require_tracker(args.tracker)
    tally = PlanTally()
    shots, records = run_sessions(controller, args.sessions, args.balls, args.batch, args.seed, args.records,
                                  world=args.world, tracker=args.tracker, launch=LAUNCHERS[args.launcher], plan=args.plan, tally=tally)
    metrics = {
        "checkpoint": str(args.checkpoint), "style": controller.style, "world": args.world, "launcher": args.launcher,
        "aim_face": controller.task.character.constraints.aim_face,
        "reach_ball": controller.task.character.constraints.reach_ball,
        "sessions": summarize_sessions(shots),
        **({"plan": tally.summary(args.plan)} if args.plan.on else {}),
        **({"motion": motion_quality(records)} if records else {}),
    }
    args.out.mkdir(parents=True, exist_ok=True)
    save_shots(shots, args.out / "shots.npz")
    for i, record in enumerate(records):
        record.save(args.out / f"session_{i:03d}.npz")
        if args.video:
            from tennislab.eval.render import render_record

            render_record(record, args.out / f"session_{i:03d}.mp4")
    if args.motion_out is not None:
        clips = (dataclasses.replace(clip, meta={**clip.meta, "name": f"session_{i:03d}"})
                 for i, clip in enumerate(r.player_clip(0) for r in records))
        write_dataset(args.motion_out, clips, info={"controller": str(args.checkpoint), "world": args.world, "seed": args.seed,
                                                    "sessions": len(records), "balls": args.balls})
    if args.analyses:
        write_analyses(shots, args.out / "analysis")
    write_json(args.out / "metrics.json", metrics)
    write_report(metrics, args.out / "report.md", title=f"Evaluation of {args.checkpoint}")
    write_resolved_config(args, args.out)
    q = metrics["sessions"]
    print(json.dumps({k: q.get(k) for k in ("hit_rate", "bounce_in_rate", "bounce_error_m") if k in q}, default=str))
    return metrics
