"""`tennislab imitate correct DATASET --policy CKPT --out DIR`: physically corrected motion.

The policy tracks every valid run of every clip from its first frame, many clips side by side; the
simulated poses become the output clips (source = "corrected", same frames, contacts, keypoints and
camera). A fall (the early-termination test of training) is counted and the character is put back
on the reference at that frame. The fall's frame and the stumble before it (`cut_before_fall_s`)
are marked invalid in the output, so the corrected dataset never shows the stumble or the jump
back as motion (the motion VAE trains on valid runs only).

The simulated swing lags its reference: on 30 min of rh1's aimed swings the tracked racket head
moved down at the labelled contacts (a median -6.5 m/s, against +9.6 in the reference), so no
face could return the launcher's typical ball in with topspin there, and the motion phase the VAE
learns from those labels put contact at the bottom of the swing. With `retime`, each own contact
is moved by the lag that best lines the simulated head's velocity up with the reference's around
it (`retime_contacts`). Off by default: a controller pretrained on retimed labels returned three
times as many balls with topspin but landed a third fewer in (480 protocol balls, docs/RESULTS.md).

Per clip we record the mean per-joint position error to the reference (MPJPE) and the falls; the
dataset summary adds jitter and foot sliding before and after correction (the paper's Table 3 shape),
and, where the clips label their own contacts, how far the simulated racket head is from the
reference's at them and how fast each rises there (`racket_at_contacts`).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Optional

import numpy as np
import torch
import tyro

from tennislab.errors import UserError
from tennislab.humanoid.builder import HumanoidConfig
from tennislab.humanoid.skeleton import BodyShape
from tennislab.imitation.env import ImitationEnv, RewardConfig, trained_env_config
from tennislab.imitation.reference import ReferenceBank, build_bank
from tennislab.io import write_json
from tennislab.motion.clip import MotionClip
from tennislab.motion.dataset import check_dataset_output, load_dataset, style_code, write_dataset
from tennislab.motion.generator.aim import racket_track
from tennislab.motion.generator.library import GRIPS
from tennislab.motion.metrics import foot_sliding, jitter
from tennislab.rl.ppo import lineage_samples, load_actor
from tennislab.rl.vecenv import policy_observation

SUMMARY_NAME = "correction.json"


@dataclasses.dataclass
class CorrectArgs:
    dataset: tyro.conf.Positional[Path]
    """motion dataset to correct"""
    policy: Path
    """trained checkpoint (model_*.pt, latest.pt, a run folder, or an exported policy)"""
    out: Path
    """new dataset folder for the corrected clips (+ correction.json)"""
    num_envs: int = 64
    """clips simulated side by side"""
    nthread: Optional[int] = None
    residual_scale: Optional[float] = None
    """None: the scale the policy was trained with"""
    fall_distance_m: Optional[float] = None
    """a fall: mean joint error above this; None: the policy's training termination distance"""
    cut_before_fall_s: float = 0.5
    """this much motion before each fall, and the fall's frame, is marked invalid"""
    torch_threads: int = 1
    retime: bool = False
    """move each own contact by the simulated swing's lag behind the reference (`retime_contacts`);
    off: the reference's frames"""
    max_lag_frames: int = 4
    """the largest lag considered"""


@dataclasses.dataclass
class Tracked:
    """What tracking a bank produced, per global frame."""

    root_pos: np.ndarray  # (F, 3)
    local_rot: np.ndarray  # (F, 24, 4)
    body_pos: np.ndarray  # (F, 24, 3)
    error: np.ndarray  # (F,) joint position error, m
    falls: np.ndarray  # (S,) falls per segment
    kept: np.ndarray  # (F,) frames outside every fall's cut


def track(env: ImitationEnv, actor: torch.nn.Module, cut_frames: int = 0) -> Tracked:
    """Run `actor` through every segment of env.bank, env.num_envs segments at a time; each fall
    drops its frame and the `cut_frames` before it (within its segment) from `kept`."""
    bank = env.bank
    n = env.num_envs
    env.auto_reset = False
    out = Tracked(
        root_pos=bank.root_pos.numpy().copy(), local_rot=bank.local_rot.numpy().copy(),
        body_pos=bank.body_pos.numpy().copy(), error=np.zeros(bank.num_frames), falls=np.zeros(bank.num_segments, dtype=int),
        kept=np.ones(bank.num_frames, dtype=bool),
    )
    back = np.arange(cut_frames + 1)
    with torch.inference_mode():
        for first in range(0, bank.num_segments, n):
            segments = torch.arange(first, min(first + n, bank.num_segments))
            # Fill spare environments with the batch's last segment; their results are ignored.
            batch = torch.cat([segments, segments[-1:].expand(n - len(segments))])
            env.reset_to(bank.start[batch])
            live = torch.arange(n) < len(segments)
            for _ in range(int(bank.length[segments].max()) - 1):
                action = actor(policy_observation(env.observe()))
                _, _, terminated, _, _ = env.step(action)
                frames = env.frame
                rows = frames[live].numpy()
                out.root_pos[rows] = env.root_pos[live].numpy()
                out.local_rot[rows] = env.local_rot[live].numpy()
                out.body_pos[rows] = env.body_pos[live].numpy()
                out.error[rows] = env.position_error()[live].numpy()
                np.add.at(out.falls, batch[terminated & live].numpy(), 1)
                live &= frames < env.segment_last
                fell = (terminated & live).nonzero()[:, 0]
                cut = frames[fell].numpy()[:, None] - back
                out.kept[cut[cut >= bank.start[batch[fell]].numpy()[:, None]]] = False
                env.reset_to(frames[fell], fell)
    return out


def _corrected_clip(clip: MotionClip, index: int, bank: ReferenceBank, tracked: Tracked, policy: Path) -> tuple[MotionClip, dict]:
    root_pos, rotations = clip.root_pos.copy(), clip.rotations.copy()
    valid = np.zeros(clip.num_frames, dtype=bool)
    errors, falls = [], 0
    for s in [s for s, c in enumerate(bank.segment_clip) if c == index]:
        lo, count, start = bank.segment_offset[s], int(bank.length[s]), int(bank.start[s])
        root_pos[lo : lo + count] = tracked.root_pos[start : start + count]
        rotations[lo : lo + count] = tracked.local_rot[start : start + count]
        valid[lo : lo + count] = tracked.kept[start : start + count]
        errors.append(tracked.error[start : start + count])
        falls += int(tracked.falls[s])
    mpjpe = float(np.concatenate(errors).mean()) if errors else float("nan")
    meta = {**clip.meta, "corrected_from": clip.meta.get("name"), "policy": str(policy), "tracking_mpjpe_m": mpjpe, "falls": falls}
    corrected = dataclasses.replace(clip, root_pos=root_pos, rotations=rotations, valid=valid, source="corrected", meta=meta)
    return corrected, {"name": clip.meta.get("name"), "frames": int(valid.sum()), "mpjpe_m": mpjpe, "falls": falls}


LAG_WINDOW = (-4, 2)
"""steps about a contact (the step that ends on it is 0) whose head velocities are lined up"""


def head_tracks(reference: MotionClip, corrected: MotionClip) -> tuple[np.ndarray, np.ndarray]:
    """(T, 3) racket head centres of the reference and of its corrected clip, in the reference's
    grip: computed once per clip for `retime_contacts` and `racket_at_contacts`."""
    grip = _grip(reference)
    return racket_track(reference, grip)[0], racket_track(corrected, grip)[0]


def retime_contacts(
    reference: MotionClip, corrected: MotionClip, max_lag: int = 4, heads: Optional[tuple[np.ndarray, np.ndarray]] = None
) -> tuple[MotionClip, list[int]]:
    """`corrected` with each own contact moved by the lag L (0 to max_lag frames) at which the
    simulated racket head's velocity over the steps about it best matches the reference's
    (least squares over LAG_WINDOW), and its position, where known, set to the midpoint of the
    head's chord over the step that now ends on it (what `aim.with_met_contacts` means by it). A
    contact whose window leaves the clip, or whose move would land on another contact or an
    invalid frame, stays. Also the lags taken, one per contact moved or kept. `heads`: the pair's
    `head_tracks`, if already computed."""
    ref_centre, centre = head_tracks(reference, corrected) if heads is None else heads
    ref_vel = np.diff(ref_centre, axis=0)
    sim_vel = np.diff(centre, axis=0)
    steps = np.arange(LAG_WINDOW[0], LAG_WINDOW[1] + 1)
    taken = {c.frame for c in corrected.contacts}
    contacts, lags = [], []
    for c in corrected.contacts:
        at = c.frame - 1 + steps  # step k runs from frame k to k + 1
        if not c.own or at[0] < 0 or at[-1] + max_lag >= len(sim_vel):
            contacts.append(c)
            continue
        error = np.array([((sim_vel[at + lag] - ref_vel[at]) ** 2).sum() for lag in range(max_lag + 1)])
        lag = int(error.argmin())
        frame = c.frame + lag
        if lag and (frame in taken or not corrected.valid[c.frame:frame + 1].all()):
            lag, frame = 0, c.frame
        taken = (taken - {c.frame}) | {frame}
        position = c.position if c.position is None else tuple(float(v) for v in 0.5 * (centre[frame - 1] + centre[frame]))
        contacts.append(dataclasses.replace(c, frame=frame, position=position))
        lags.append(lag)
    return dataclasses.replace(corrected, contacts=contacts), lags


def _grip(clip: MotionClip) -> str:
    return GRIPS.get(style_code(clip.handedness, clip.backhand), "eastern")


def racket_at_contacts(reference: MotionClip, corrected: MotionClip, heads: Optional[tuple[np.ndarray, np.ndarray]] = None) -> np.ndarray:
    """(K, 3) per own contact of `reference` whose step is valid in both clips: how far the
    simulated racket head's chord midpoint over the step that ends on the contact frame (where the
    controller's environment meets the ball) is from the reference's, in metres, and the head's
    vertical velocity over that step in the reference and in the simulation (m/s; rising > 0,
    which topspin needs). What a tennis swing needs tracked, where the mean joint error says little.
    `heads`: the pair's `head_tracks`, if already computed."""
    ref, sim = head_tracks(reference, corrected) if heads is None else heads
    frames = np.array([c.frame for c in reference.contacts if c.own and 1 <= c.frame < len(ref)], dtype=int)
    valid = reference.valid & corrected.valid
    frames = frames[valid[frames - 1] & valid[frames]]
    mid_ref, mid_sim = 0.5 * (ref[frames - 1] + ref[frames]), 0.5 * (sim[frames - 1] + sim[frames])
    rise = lambda head: (head[frames, 2] - head[frames - 1, 2]) * reference.fps
    return np.stack([np.linalg.norm(mid_sim - mid_ref, axis=1), rise(ref), rise(sim)], axis=1)


def _racket_summary(rows: np.ndarray) -> Optional[dict]:
    if not len(rows):
        return None
    return {"contacts": len(rows), "head_distance_m": {"q50": float(np.median(rows[:, 0])), "q90": float(np.quantile(rows[:, 0], 0.9))},
            "head_rise_m_s_median": {"reference": float(np.median(rows[:, 1])), "corrected": float(np.median(rows[:, 2]))}}


def kept_runs(frames: np.ndarray, kept: np.ndarray) -> list[np.ndarray]:
    """The runs of consecutive kept frames of one segment's array (first axis: frames)."""
    edges = np.flatnonzero(np.diff(np.r_[0, kept.astype(np.int8), 0]))
    return [frames[a:b] for a, b in zip(edges[0::2], edges[1::2])]


def _quality(positions: list[np.ndarray], fps: float, shape: BodyShape) -> dict[str, float]:
    """Frame-weighted jitter (10^3 m/s^3) and foot sliding (cm) over clips' joint positions."""
    long_enough = [p for p in positions if len(p) >= 4]
    frames = np.array([len(p) for p in long_enough], dtype=float)
    jit = np.array([jitter(p, fps) for p in long_enough])
    slide = np.array([foot_sliding(p, shape) for p in long_enough])
    ok = np.isfinite(slide)
    return {
        "jitter_1e3_m_s3": float((jit * frames).sum() / frames.sum()) if len(frames) else float("nan"),
        "foot_sliding_cm": float((slide[ok] * frames[ok]).sum() / frames[ok].sum()) if ok.any() else float("nan"),
    }


def run(args: CorrectArgs) -> dict:
    if args.num_envs < 1:
        raise UserError("num_envs must be at least 1")
    if args.max_lag_frames < 0:
        raise UserError(f"--max-lag-frames must be zero or more, got {args.max_lag_frames}")
    if args.cut_before_fall_s < 0:
        raise UserError(f"--cut-before-fall-s must be zero or more, got {args.cut_before_fall_s}")
    torch.set_num_threads(args.torch_threads)
    check_dataset_output(args.out)
    dataset = load_dataset(args.dataset)
    clips = list(dataset.clips())
    if not clips:
        raise UserError(f"{args.dataset} holds no clips")
    actor, state = load_actor(args.policy)
    meta = state.get("meta", {})
    env_cfg = trained_env_config(meta, args.policy)
    if args.residual_scale is not None:
        env_cfg = dataclasses.replace(env_cfg, residual_scale=args.residual_scale)
    if args.fall_distance_m is not None:
        env_cfg = dataclasses.replace(env_cfg, termination_distance_m=args.fall_distance_m)
    trained_shape = BodyShape(**meta["humanoid"]["shape"]) if "humanoid" in meta else clips[0].shape
    bank = build_bank(clips, trained_shape, clips[0].fps)
    env_cfg = dataclasses.replace(
        env_cfg, num_envs=min(args.num_envs, bank.num_segments), nthread=args.nthread, max_episode_frames=int(bank.length.max()) + 1,
        reward=RewardConfig(),
    )
    humanoid = HumanoidConfig(shape=trained_shape, handedness=clips[0].handedness, backhand=clips[0].backhand)
    env = ImitationEnv(bank, env_cfg, humanoid)
    if env.num_obs != state["num_obs"] or env.num_actions != state["num_actions"]:
        raise UserError(f"{args.policy} expects {state['num_obs']} observations / {state['num_actions']} actions, this task has {env.num_obs} / {env.num_actions}")
    try:
        tracked = track(env, actor, round(args.cut_before_fall_s * bank.fps))
    finally:
        env.close()
    results = [_corrected_clip(clip, i, bank, tracked, args.policy) for i, clip in enumerate(clips)]
    heads = [head_tracks(reference, corrected) for reference, (corrected, _) in zip(clips, results)]
    at_contacts = np.concatenate([racket_at_contacts(ref, cor, h) for ref, (cor, _), h in zip(clips, results, heads)])
    lags: list[int] = []
    if args.retime:
        retimed = [retime_contacts(ref, cor, args.max_lag_frames, h) for ref, (cor, _), h in zip(clips, results, heads)]
        results = [(clip, row) for (clip, _), (_, row) in zip(retimed, results)]
        lags = [lag for _, clip_lags in retimed for lag in clip_lags]
    write_dataset(args.out, (clip for clip, _ in results), info={"corrected_from": str(args.dataset), "policy": str(args.policy)})
    per_clip = [row for _, row in results]
    spans = [slice(int(s), int(s) + int(n)) for s, n in zip(bank.start, bank.length)]
    tracked_frames = np.concatenate([tracked.error[sl] for sl in spans])
    # Quality before and after on the same frames: the kept runs (a fall's jump back is no motion).
    before = [run for sl in spans for run in kept_runs(bank.body_pos[sl].numpy(), tracked.kept[sl])]
    after = [run for sl in spans for run in kept_runs(tracked.body_pos[sl], tracked.kept[sl])]
    summary = {
        "dataset": str(args.dataset),
        "policy": str(args.policy),
        "policy_samples": lineage_samples(state),
        "clips": len(clips),
        "frames": int(len(tracked_frames)),
        "mpjpe_m": float(tracked_frames.mean()),
        "falls": int(tracked.falls.sum()),
        "fall_distance_m": env_cfg.termination_distance_m,
        "fall_rate": float(np.mean([row["falls"] > 0 for row in per_clip])),
        "falls_per_minute": float(tracked.falls.sum() / (len(tracked_frames) / bank.fps / 60.0)),
        "kept_fraction": float(np.concatenate([tracked.kept[sl] for sl in spans]).mean()),
        "cut_before_fall_s": args.cut_before_fall_s,
        "racket_at_own_contacts": _racket_summary(at_contacts),
        "retimed_contacts": ({"contacts": len(lags), "lag_frames": {str(k): lags.count(k) for k in sorted(set(lags))}}
                             if args.retime else None),
        "before": _quality(before, bank.fps, trained_shape),
        "after": _quality(after, bank.fps, trained_shape),
        "per_clip": per_clip,
    }
    write_json(args.out / SUMMARY_NAME, summary)
    print(json.dumps({k: v for k, v in summary.items() if k != "per_clip"}, indent=2))
    return summary
