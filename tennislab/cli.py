"""The `tennislab` command: one subcommand per pipeline stage.

Each leaf command is a function `run(args: SomeDataclass)` in its stage's package; tyro turns the
dataclass into flags. Commands are imported only when run, so `tennislab --help` stays instant.
Stages register themselves by adding a line to COMMANDS below.
"""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import sys
import typing
from typing import Callable, Union

import tyro

from tennislab.errors import UserError

# name -> ("module:function", help) for a leaf, or name -> (help, {sub: leaf}) for a group.
Leaf = tuple[str, str]
Group = tuple[str, dict[str, Leaf]]
COMMANDS: dict[str, Union[Leaf, Group]] = {
    "version": ("tennislab.cli:version", "print the tennislab version and its key dependencies"),
    "demo": ("tennislab.demo:run", "the ball machine alone: incoming balls over the court, rendered to MP4, landings printed"),
    "calibrate": ("tennislab.video.camera_track:run", "broadcast video -> per-frame court camera (camera.json), replays and cut-aways as null"),
    "annotate": ("tennislab.video.annotate:run", "broadcast video -> camera, near-player track, 2D/3D pose, root trajectory, motion dataset"),
    "humanoid": ("tennislab.humanoid.export:run", "write one player's generated MJCF (body shape, hand, grip, racket) for inspection"),
    "ball": ("tennislab.physics.cli:ball", "simulate one ball: flight with drag and Magnus, bounces, net"),
    "court": ("tennislab.viz.commands:court", "render the empty court of a surface preset (PNG, or an orbiting MP4)"),
    "view": ("tennislab.viz.viewer:run", "a match record (session or rally) in the browser: play, scrub, camera presets, shot details"),
    "render": ("tennislab.eval.render:run", "MP4 of a match record (session or rally): the players and ball on the court"),
    "motion": ("motion data: generate, import, render, stats", {
        "generate": ("tennislab.motion.generator.library:run", "generate a seeded tennis motion dataset of one player style (rh1, rh2, lh2)"),
        "import": ("tennislab.motion.commands:import_motion", "retarget mocap (BVH files, the DeepMimic clips in pybullet) onto our skeleton as a dataset"),
        "export": ("tennislab.motion.commands:export_motion", "write a clip as BVH (opens in Blender)"),
        "render": ("tennislab.motion.commands:render", "MP4 of the humanoid playing a clip kinematically on the court"),
        "stats": ("tennislab.motion.commands:stats", "minutes, clips, shots by stroke, jitter and foot sliding of a dataset"),
    }),
    "embed": ("motion embedding: train, sample", {
        "train": ("tennislab.embedding.train:run", "train a motion VAE (with motion phase) on a motion dataset of one player style"),
        "sample": ("tennislab.embedding.commands:sample", "roll a trained motion VAE out from a ready pose into a motion clip (.npz) or video (.mp4)"),
    }),
    "imitate": ("low-level imitation policy: train, correct", {
        "train": ("tennislab.imitation.train:run", "PPO-train the physics tracker (stage pretrain on mocap, finetune on tennis); resumable"),
        "correct": ("tennislab.imitation.correct:run", "run a policy on every clip of a dataset; write the simulated motion (source=corrected)"),
    }),
    "rally": ("tennislab.eval.rally:run", "the main job: two shipped controllers play rallies; MP4 of the busiest court's rallies, rally summary printed"),
    "eval": ("tennislab.eval.protocol:run", "the paper's protocol: sessions of 15 random balls; hit rate, bounce-in, bounce error quantiles, motion quality, plots"),
    "control": ("high-level tennis controller: pretrain, refine, train", {
        "pretrain": ("tennislab.control.demos:run", "behaviour-clone the high-level policy from generated rallies replayed through the MVAE, with balls that meet their contacts"),
        "refine": ("tennislab.control.search:run", "best-of-K branch search around the policy's own play, cloned back into it (rounds, in either world)"),
        "train": ("tennislab.control.train:run", "PPO-train the high-level policy over MVAE latents + wrist corrections, curriculum stage 1-3; resumable"),
    }),
    "bench": ("run a benchmark; figures as ratios measured in one run", {
        "ball": ("tennislab.physics.bench:ball", "ball flight, forecasts of 4,096 balls and the swept racket test"),
        "sim": ("tennislab.sim.bench:run", "batched simulation: policy samples/s at 30 Hz beside the raw mujoco.rollout bound"),
        "sim-stability": ("tennislab.sim.bench:stability", "random PD targets over many 10 s episodes; count unstable worlds"),
        "imitate": ("tennislab.imitation.bench:run", "imitation PPO: end-to-end training samples/s beside the sim-only figure of the same run"),
        "control": ("tennislab.control.bench:run", "tennis task: kinematic pre-training world vs physics world, samples/s"),
        "embed": ("tennislab.embedding.bench:run", "motion VAE decoding: frames/s for 4,096 characters at once"),
        "calibrate": ("tennislab.video.camera_bench:run", "court camera: full search vs tracking step vs whole clip, s/frame"),
    }),
}


def version(args: "VersionArgs") -> None:
    """Print the versions that matter for reproducing a run."""
    import mujoco
    import numpy
    import torch

    from tennislab import __version__

    print(f"tennislab {__version__}")
    if args.verbose:
        print(f"mujoco {mujoco.__version__}\ntorch {torch.__version__}\nnumpy {numpy.__version__}")


@dataclasses.dataclass
class VersionArgs:
    verbose: bool = False
    """also print mujoco, torch and numpy versions"""


def _resolve(target: str) -> Callable:
    module_name, func_name = target.split(":")
    return getattr(importlib.import_module(module_name), func_name)


def _usage(prog: str, entries: dict[str, Union[Leaf, Group]], about: str) -> str:
    lines = [f"usage: {prog} COMMAND [ARGS...]", "", about, "", "commands:"]
    width = max(len(n) for n in entries)
    for name, entry in entries.items():
        help_text = entry[0] if isinstance(entry[1], dict) else entry[1]
        lines.append(f"  {name.ljust(width)}  {help_text}")
    lines += ["", f"Run '{prog} COMMAND --help' for a command's options."]
    return "\n".join(lines)


def _run_leaf(prog: str, target: str, help_text: str, argv: list[str]) -> None:
    func = _resolve(target)
    params = list(inspect.signature(func).parameters.values())
    if len(params) != 1:
        raise TypeError(f"{target} must take exactly one config argument")
    hints = typing.get_type_hints(func, sys.modules[func.__module__].__dict__)
    args_type = hints[params[0].name]
    args = tyro.cli(args_type, args=argv, prog=prog, description=help_text)
    func(args)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    prog = "tennislab"
    entries: dict[str, Union[Leaf, Group]] = COMMANDS
    about = "Physically simulated tennis players learned from broadcast video."
    try:
        while True:
            if not argv or argv[0] in ("-h", "--help"):
                print(_usage(prog, entries, about))
                return 0 if argv else 2
            name, argv = argv[0], argv[1:]
            if name not in entries:
                print(f"{prog}: error: unknown command '{name}'\n\n{_usage(prog, entries, about)}", file=sys.stderr)
                return 2
            entry = entries[name]
            prog = f"{prog} {name}"
            if isinstance(entry[1], dict):
                about, entries = entry
                continue
            _run_leaf(prog, entry[0], entry[1], argv)
            return 0
    except UserError as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
