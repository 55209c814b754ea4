"""The `tennislab motion ...` commands: import mocap, export BVH, render a clip, dataset stats."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Optional

import numpy as np
import tyro

from tennislab.config import to_dict, write_resolved_config
from tennislab.errors import UserError
from tennislab.humanoid.skeleton import BodyShape
from tennislab.motion.clip import MotionClip, load_clip
from tennislab.motion.dataset import MANIFEST_NAME, load_dataset, write_dataset
from tennislab.motion.retarget import DEFAULT_START_XY


@dataclasses.dataclass
class ImportArgs:
    inputs: tyro.conf.Positional[tuple[str, ...]]
    """.bvh files, and/or DeepMimic clip names from the installed pybullet (walk, run, jump, ...);
    'deepmimic' stands for all of them"""
    out: Path
    """dataset folder to write (clips + dataset.json)"""
    fps: float = 30.0
    """frame rate of the imported clips (the mocap is resampled to it)"""
    cycles: int = 1
    """repeat each looping DeepMimic clip (walk, run, ...) this many times"""
    height_m: Optional[float] = None
    """height of the body the motion is retargeted onto (default 1.85 m; our own BVH exports keep their body)"""
    start_xy: tuple[float, float] = DEFAULT_START_XY
    """court position where each retargeted clip starts (our own BVH exports keep theirs)"""


def _imported_clips(args: ImportArgs):
    from tennislab.motion import deepmimic
    from tennislab.motion.bvh import import_bvh

    shape = None if args.height_m is None else BodyShape(height_m=args.height_m)
    for item in args.inputs:
        if item.lower().endswith(".bvh"):
            yield import_bvh(item, shape=shape, fps=args.fps, start_xy=args.start_xy)
            continue
        names = deepmimic.available_motions()
        chosen = names if item == "deepmimic" else [item]
        for name in chosen:
            if name not in names:
                raise UserError(f"{name!r} is neither a .bvh file nor a DeepMimic clip ({', '.join(names)})")
            path = deepmimic.motions_dir() / f"humanoid3d_{name}.txt"
            loops = deepmimic.clip_loops(path)
            cycles = args.cycles if loops else 1
            yield deepmimic.load_deepmimic(path, fps=args.fps, cycles=cycles, shape=shape or BodyShape(), start_xy=args.start_xy)


def import_motion(args: ImportArgs) -> None:
    """Retarget mocap (BVH, DeepMimic) onto our skeleton and write it as a dataset."""
    if not args.inputs:
        raise UserError("name at least one .bvh file or DeepMimic clip")
    if (args.height_m is not None and args.height_m <= 0) or args.cycles < 1 or args.fps <= 0:
        raise UserError("height_m and fps must be positive and cycles at least 1")
    clips = list(_imported_clips(args))  # everything is read and checked before anything is written
    dataset = write_dataset(args.out, clips, info={"command": "motion import", "config": to_dict(args)})
    write_resolved_config(args, args.out)
    print(f"wrote {len(dataset)} clips, {dataset.duration_s / 60:.2f} min, to {args.out}")


def _posed(clip: MotionClip) -> MotionClip:
    """The clip with a pose in every frame (invalid ones hold the last valid pose)."""
    try:
        return clip.held_invalid()
    except ValueError as err:
        raise UserError(f"cannot show the clip: {err}") from None


@dataclasses.dataclass
class ExportArgs:
    clip: tyro.conf.Positional[Path]
    """motion clip (.npz)"""
    out: Path
    """BVH file to write"""


def export_motion(args: ExportArgs) -> None:
    """Write a clip as BVH (y up, metres), e.g. to open it in Blender; invalid frames hold the
    last valid pose (BVH has no validity mask)."""
    from tennislab.motion.bvh import export_bvh

    if args.out.suffix.lower() != ".bvh":
        raise UserError(f"output {args.out} must end in .bvh")
    clip = load_clip(args.clip)
    export_bvh(args.out, _posed(clip))
    print(f"wrote {clip.num_frames} frames to {args.out}")


@dataclasses.dataclass
class StatsArgs:
    dataset: tyro.conf.Positional[Path]
    """dataset folder (or its dataset.json), or one clip (.npz)"""
    json: bool = False
    """print the figures as JSON"""
    style: Optional[str] = None
    """only clips of this style (rh1, rh2, lh2, ...)"""


def stats(args: StatsArgs) -> None:
    """Minutes, clips, shots by stroke, jitter and foot sliding of a dataset."""
    from tennislab.motion.stats import format_stats, motion_stats

    if args.dataset.suffix == ".npz":
        clips = [load_clip(args.dataset)]
    else:
        dataset = load_dataset(args.dataset)
        if args.style is not None:
            dataset = dataset.select(style=args.style)
        clips = dataset.clips()
    result = motion_stats(clips)
    if result.clips == 0:
        raise UserError(f"{args.dataset} holds no clips" + (f" of style {args.style}" if args.style else ""))
    print(json.dumps(dataclasses.asdict(result), indent=2) if args.json else format_stats(result))


@dataclasses.dataclass
class RenderArgs:
    clip: tyro.conf.Positional[Path]
    """motion clip (.npz), or a dataset folder with --index"""
    out: Path
    """video to write (.mp4)"""
    index: int = 0
    """which clip of a dataset folder"""
    camera: str = "follow"
    """follow (behind the player, tracking it) or a fixed preset: broadcast, far, side, high, player"""
    width: int = 1280
    height: int = 720
    start_s: float = 0.0
    duration_s: Optional[float] = None
    """render only this much of the clip (default: to its end)"""
    shadows: bool = True


def _ball_positions(clip: MotionClip, before: int, after: int) -> np.ndarray:
    """(T, 1, 3) the visual ball at each labelled contact point from `before` frames ahead of the
    contact to `after` frames past it, and under the court otherwise."""
    pos = np.tile([0.0, 0.0, -1.0], (clip.num_frames, 1, 1))
    for c in clip.contacts:
        if c.position is not None:
            pos[max(0, c.frame - before) : c.frame + after + 1, 0] = c.position
    return pos


def clip_qpos(clip: MotionClip, model, layout) -> np.ndarray:
    """(T, nq) the model's qpos playing `clip` on `layout`'s player (others stay at qpos0);
    invalid frames hold the last valid pose."""
    import torch

    from tennislab.kinematics.fk import rotations_to_joint_angles

    clip = _posed(clip)
    root_quat, angles = rotations_to_joint_angles(torch.as_tensor(clip.rotations))
    qpos = np.tile(model.qpos0, (clip.num_frames, 1))
    qpos[:, layout.root_qpos_adr : layout.root_qpos_adr + 3] = clip.root_pos
    qpos[:, layout.root_qpos_adr + 3 : layout.root_qpos_adr + 7] = root_quat.numpy()
    qpos[:, layout.hinge_qpos_adr] = angles.numpy().reshape(clip.num_frames, -1)
    return qpos


def render(args: RenderArgs) -> None:
    """The humanoid playing a clip kinematically on the court, as an MP4."""
    from tennislab.humanoid.builder import HumanoidConfig
    from tennislab.sim.world import build_world
    from tennislab.viz.cameras import camera_preset, follow_cameras
    from tennislab.viz.render import FrameStates, RenderConfig, render_video

    if args.clip.is_dir() or args.clip.name == MANIFEST_NAME:
        dataset = load_dataset(args.clip)
        if not 0 <= args.index < len(dataset):
            raise UserError(f"--index {args.index} is outside the dataset's {len(dataset)} clips")
        clip = dataset.clip(args.index)
    else:
        clip = load_clip(args.clip)
    start = int(round(args.start_s * clip.fps))
    stop = clip.num_frames if args.duration_s is None else start + int(round(args.duration_s * clip.fps))
    if not 0 <= start < min(stop, clip.num_frames):
        raise UserError(f"nothing to render between {args.start_s} s and the clip's end ({clip.duration_s:.2f} s)")
    clip = clip.slice(start, min(stop, clip.num_frames))
    config = RenderConfig(width=args.width, height=args.height, fps=clip.fps, shadows=args.shadows)
    config.validate(video=True)
    player = HumanoidConfig(shape=clip.shape, handedness=clip.handedness, backhand=clip.backhand)
    if "grip" in clip.meta:  # generated clips record the grip their swings were solved for
        player = dataclasses.replace(player, grip=clip.meta["grip"])
    model, layouts = build_world([player])
    states = FrameStates(qpos=clip_qpos(clip, model, layouts[0]), mocap_pos=_ball_positions(clip, before=4, after=2))
    if args.camera == "follow":
        cameras = follow_cameras(clip.root_pos[:, :2], clip.fps)
    else:
        cameras = camera_preset(args.camera)
    render_video(model, states, cameras, args.out, config)
    print(f"wrote {clip.num_frames} frames ({clip.duration_s:.1f} s) to {args.out}")
