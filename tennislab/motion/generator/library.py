"""The generated tennis motion library: `tennislab motion generate --style rh1 --minutes 30 --out DIR`.

Points are planned (plan.py), their key poses solved in batches through forward kinematics
(poses.py), then feet, pelvis and legs laid out (assemble.py, footwork.py) and the free hand
attached to the racket by a second batched solve. Everything is generated for a right-handed
player and mirrored for left-handed styles. Seeded: the same (style, seed) gives the same files.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Iterator, Literal

import numpy as np
import torch

from tennislab.config import write_resolved_config
from tennislab.errors import UserError
from tennislab.humanoid.skeleton import JOINT_INDEX, MIRROR, joint_offsets
from tennislab.kinematics.fk import forward_kinematics
from tennislab.kinematics.rotations import matrix_to_quat, quat_to_matrix
from tennislab.motion.clip import Contact, MotionClip
from tennislab.motion.dataset import write_dataset
from tennislab.motion.generator.aim import aim_swings, with_met_contacts
from tennislab.motion.generator.assemble import PointBuilder, Swings
from tennislab.motion.generator.footwork import LEG_REACH, foot_tracks, leg_ik, leg_length, min_jerk, reach_limited_height, two_bone_ik
from tennislab.motion.generator.plan import FPS, plan_point
from tennislab.motion.generator.poses import KeyBatch, local_rotations, pelvis_quat, racket_points, solve_key_poses
from tennislab.motion.generator.styles import STYLES, Style

GRIPS = {"rh1": "eastern", "rh2": "semi_western", "lh2": "semi_western"}
"""the paper's players: Federer (eastern forehand), Djokovic and Nadal (semi-western)"""
POINTS_PER_BATCH = 64


@dataclasses.dataclass
class GenerateArgs:
    """Generate a seeded tennis motion dataset of one player style."""

    out: Path
    """output dataset folder (clips + dataset.json + config.json)"""
    style: Literal["rh1", "rh2", "lh2"] = "rh1"
    """rh1: right-handed one-handed backhand, rh2: right-handed two-handed, lh2: left-handed two-handed"""
    minutes: float = 30.0
    """total length of motion to generate"""
    seed: int = 0
    swings: Swings = "keyed"
    """keyed: swings pass contact as their key poses give (their returns of a typical ball 1 % in:
    scripts/swing_returns.py); aimed: the face and the head's path at contact are solved to send a
    typical ball deep into the far court (tennislab.motion.generator.aim)"""


def _rng(style: Style, seed: int, batch: int) -> np.random.Generator:
    return np.random.default_rng([seed, list(STYLES).index(style.code), batch])


def _quats_from_matrices(m: np.ndarray) -> np.ndarray:
    return matrix_to_quat(torch.as_tensor(m)).numpy()


def _point_motion(builder: PointBuilder, offsets: np.ndarray, racket) -> dict:
    """Per-frame root, local rotations and free-hand schedule of one solved point."""
    plan = builder.plan
    t = np.arange(plan.num_frames) / FPS
    pelvis, angles = builder.upper_body(t)
    plants, (xt, xv), (zt, zv) = builder.lower_body_plan()
    order_x, order_z = np.argsort(xt, kind="stable"), np.argsort(zt, kind="stable")
    root_xy = min_jerk(xt[order_x], xv[order_x], t)
    z_nominal = min_jerk(zt[order_z], zv[order_z], t)
    feet, feet_yaw, planted = foot_tracks(plants, t, builder.ankle_z)
    pelvis_rot = quat_to_matrix(pelvis_quat(torch.as_tensor(pelvis))).numpy()
    # Highest pelvis each planted leg allows, with a little slack for the smoothing.
    limit = np.full(len(t), np.inf)
    for foot, side in ((0, "L"), (1, "R")):
        hip_off = pelvis_rot @ offsets[JOINT_INDEX[f"{side}_Hip"]]
        horiz = np.linalg.norm(root_xy + hip_off[:, :2] - feet[foot, :, :2], axis=-1)
        reach = 0.985 * LEG_REACH * leg_length(offsets, side)
        vertical = np.sqrt(np.maximum(reach**2 - horiz**2, 0.05**2))
        limit = np.where(planted[foot], np.minimum(limit, feet[foot, :, 2] + vertical - hip_off[:, 2]), limit)
    # Never squat below a deep crouch: past that a leg stretches its foot off the plant instead.
    z = np.maximum(reach_limited_height(z_nominal, limit, FPS), builder.stance_z_max - 0.2 * builder.scale)
    root = np.concatenate([root_xy, z[:, None]], axis=1)
    rotations = local_rotations(torch.as_tensor(pelvis), torch.as_tensor(angles)).numpy()
    for foot, side in ((0, "L"), (1, "R")):
        hip = root + pelvis_rot @ offsets[JOINT_INDEX[f"{side}_Hip"]]
        hip_m, knee_m, ankle_m = leg_ik(hip, pelvis_rot, feet[foot], feet_yaw[foot], offsets, side)
        for name, m in (("Hip", hip_m), ("Knee", knee_m), ("Ankle", ankle_m)):
            rotations[:, JOINT_INDEX[f"{side}_{name}"]] = _quats_from_matrices(m)
        rotations[:, JOINT_INDEX[f"{side}_Toe"]] = [1.0, 0.0, 0.0, 0.0]
    held, hold_points = builder.free_hand_schedule(t, racket)
    return {"root": root, "rotations": rotations, "held": held, "hold_points": hold_points}


def attach_free_hand(motion: dict, offsets: np.ndarray) -> None:
    """Where the free hand holds the racket, re-aim the free arm at the held point (two-bone IK)."""
    frames = np.flatnonzero(motion["held"])
    if len(frames) == 0:
        return
    rotations = motion["rotations"][frames]
    with torch.no_grad():
        pos, rot = forward_kinematics(torch.as_tensor(motion["root"][frames]), torch.as_tensor(rotations), offsets)
    pos, mats = pos.numpy(), quat_to_matrix(rot).numpy()
    wrist, shoulder = JOINT_INDEX["R_Wrist"], JOINT_INDEX["L_Shoulder"]
    target = pos[:, wrist] + np.einsum("tij,tj->ti", mats[:, wrist], motion["hold_points"][frames])
    free_wrist = quat_to_matrix(torch.as_tensor(rotations[:, JOINT_INDEX["L_Wrist"]])).numpy()
    lower = offsets[JOINT_INDEX["L_Wrist"]] + free_wrist @ offsets[JOINT_INDEX["L_Hand"]]
    hinge = np.array([0.0, 0.0, 1.0])
    shoulder_local, elbow_local = two_bone_ik(
        pos[:, shoulder], mats[:, JOINT_INDEX["L_Thorax"]], offsets[JOINT_INDEX["L_Elbow"]], lower, hinge, -1.0,
        target, mats[:, shoulder] @ hinge, max_reach=0.995,
    )
    motion["rotations"][frames, shoulder] = _quats_from_matrices(shoulder_local)
    motion["rotations"][frames, JOINT_INDEX["L_Elbow"]] = _quats_from_matrices(elbow_local)


def mirror_clip_arrays(root: np.ndarray, rotations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mirror a motion across the court's x = 0 plane: right-handed play becomes left-handed."""
    root = root * np.array([-1.0, 1.0, 1.0])
    rot = rotations[:, list(MIRROR)] * np.array([1.0, 1.0, -1.0, -1.0])
    return root, rot


def generate_clips(style_code: str, minutes: float, seed: int = 0, swings: Swings = "keyed") -> Iterator[MotionClip]:
    """Generated points of one style, one clip each, until `minutes` of motion have been produced
    (checked here, before anything is generated)."""
    if style_code not in STYLES:
        raise UserError(f"unknown style {style_code!r}; choose one of {', '.join(STYLES)}")
    if not (minutes > 0 and np.isfinite(minutes)):
        raise UserError(f"--minutes must be a positive number, got {minutes}")
    if swings not in ("keyed", "aimed"):
        raise UserError(f"swings must be 'keyed' or 'aimed', got {swings!r}")
    return _generate(STYLES[style_code], minutes, seed, swings)


def _generate(style: Style, minutes: float, seed: int, swings: Swings) -> Iterator[MotionClip]:
    style_code = style.code
    offsets = joint_offsets(style.shape)
    grip = GRIPS[style_code]
    racket = racket_points(grip, style.shape)
    produced = 0.0
    batch_index = 0
    clip_index = 0
    while produced < minutes * 60.0:
        rng = _rng(style, seed, batch_index)
        builders = []
        while produced < minutes * 60.0 and len(builders) < POINTS_PER_BATCH:
            plan = plan_point(style, rng)
            builders.append(PointBuilder(style, plan, rng, offsets, swings))
            produced += plan.num_frames / FPS
        requests = [b.contact_requests(racket) for b in builders]
        batch = KeyBatch(*(np.array(c) for c in zip(*(row for rows in requests for row in rows))))
        solved = solve_key_poses(batch, offsets, racket)
        start = 0
        for b, rows in zip(builders, requests):
            stop = start + len(rows)
            b.accept(solved.root[start:stop], solved.pelvis[start:stop], solved.angles[start:stop])
            start = stop
        if swings == "aimed":
            # Its own stream, so that the keyed motion of a seed stays what it was.
            aim_swings(builders, offsets, racket, np.random.default_rng([seed, list(STYLES).index(style_code), batch_index, 1]))
        for b in builders:
            motion = _point_motion(b, offsets, racket)
            attach_free_hand(motion, offsets)
            clip = _to_clip(style, b, motion, seed, clip_index, grip, swings)
            yield with_met_contacts(clip, grip) if swings == "aimed" else clip
            clip_index += 1
        batch_index += 1


def _to_clip(style: Style, builder: PointBuilder, motion: dict, seed: int, index: int, grip: str, swings: Swings) -> MotionClip:
    plan = builder.plan
    root, rotations = motion["root"], motion["rotations"]
    contacts = [Contact(frame=f, own=False) for f in plan.opponent_frames if 0 <= f < plan.num_frames]
    for shot in plan.shots:
        key = next(k for k in builder.keys if k.shot is not None and k.contact is shot.contact)
        contacts.append(Contact(frame=shot.contact_frame, own=True, stroke=shot.stroke, position=tuple(float(v) for v in key.contact)))
    if style.handedness == "left":
        root, rotations = mirror_clip_arrays(root, rotations)
        contacts = [dataclasses.replace(c, position=None if c.position is None else (-c.position[0], c.position[1], c.position[2])) for c in contacts]
    contacts.sort(key=lambda c: c.frame)
    kind = "serve" if plan.serving else "return"
    return MotionClip(
        fps=FPS, root_pos=root, rotations=rotations, shape=style.shape, source="generated", player=style.player,
        handedness=style.handedness, backhand=style.backhand, contacts=contacts,
        meta={"name": f"{style.code}_{kind}_{index:05d}", "generator": "tennislab.motion.generator", "seed": seed, "style": style.code, "grip": grip,
              **({} if swings == "keyed" else {"swings": swings})},
    )


def run(args: GenerateArgs) -> None:
    """CLI: write the dataset, its resolved config, and a one-line summary."""
    out = Path(args.out)
    began, cpu_began = time.perf_counter(), time.process_time()
    # The solver's tensors are small: one thread wastes less on a shared CPU than several.
    torch.set_num_threads(1)
    clips = generate_clips(args.style, args.minutes, args.seed, args.swings)
    info = {"generator": "tennislab.motion.generator", "style": args.style, "seed": args.seed, "minutes": args.minutes}
    if args.swings != "keyed":
        info["swings"] = args.swings
    dataset = write_dataset(out, clips, info=info)
    write_resolved_config(args, out)
    print(f"wrote {len(dataset)} clips, {dataset.duration_s / 60:.1f} min of {args.style} to {out} "
          f"({sum(dataset.shots().values())} shots: {dataset.shots()}) in {time.perf_counter() - began:.0f} s "
          f"({time.process_time() - cpu_began:.0f} s of CPU)")
