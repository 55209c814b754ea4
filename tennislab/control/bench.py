"""`tennislab bench control`: what the kinematic pre-training world buys over the physics world.

One run times environment steps of the tennis task (zero actions, batched) in the kinematic
world (MVAE pose + forward kinematics + ball) and in the physics world (the same plus the
low-level policy and MuJoCo simulation of the body), at 120 Hz and 360 Hz ball/contact rates,
and both worlds with the face aim (`control.face.aim_faces`: its probe of the frame ahead runs
on every frame with a ball in play; in the physics world each pass adds a trial step of the bodies
within reach of their ball), and both with the racket reach too (`control.reach.reach_balls`, its
passes before the face aim's); the figure is policy samples per second and the ratio to the physics world.
"""

from __future__ import annotations

import dataclasses

import torch

from tennislab.benchmark import compare, report
from tennislab.control.character import CharacterConfig, ConstraintConfig
from tennislab.control.env import TennisEnv, stage_task
from tennislab.control.train import embedding_path
from tennislab.embedding.rollout import MotionEmbedding


@dataclasses.dataclass
class BenchArgs:
    style: str = "rh1"
    num_envs: int = 64
    steps: int = 10
    """control steps per timed call"""
    rounds: int = 3
    threads: int = 1
    json: bool = False


def run(args: BenchArgs) -> dict:
    torch.set_num_threads(args.threads)
    embedding = MotionEmbedding.load(embedding_path(args.style))
    zero = torch.zeros(args.num_envs, embedding.latent_dim + 3)

    def stepper(**task):
        env = TennisEnv(embedding, stage_task(2, num_envs=args.num_envs, launch_pool=64, **task))

        def call() -> None:
            for _ in range(args.steps):
                env.step(zero)

        return call

    work = float(args.num_envs * args.steps)
    aim = CharacterConfig(constraints=ConstraintConfig(aim_face=True))
    aim_reach = CharacterConfig(constraints=ConstraintConfig(aim_face=True, reach_ball=True))
    timings = compare({
        "physics world (low-level policy + MuJoCo body at 120 Hz), ball at 360 Hz": (stepper(world="physics"), work),
        "kinematic world, ball at 360 Hz": (stepper(), work),
        "kinematic world, ball at 120 Hz": (stepper(physics_hz=120), work),
        "kinematic world with the face aim, ball at 360 Hz": (stepper(character=aim), work),
        "physics world with the face aim, ball at 360 Hz": (stepper(world="physics", character=aim), work),
        "kinematic world with the racket reach and the face aim, ball at 360 Hz": (stepper(character=aim_reach), work),
        "physics world with the racket reach and the face aim, ball at 360 Hz": (stepper(world="physics", character=aim_reach), work),
    }, unit="samples", rounds=args.rounds)
    return report(f"tennis task steps, {args.num_envs} environments", timings, as_json=args.json,
                  extra={"num_envs": args.num_envs, "steps_per_call": args.steps, "threads": args.threads})
