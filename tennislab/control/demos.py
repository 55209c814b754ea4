"""`tennislab control pretrain`: demonstrations from the generated library, and behaviour cloning.

Beyond the paper, to make the high-level policy affordable on our machines. PPO from scratch
over MVAE latents pays only once a swing meets a ball, which random latents almost never do (the
paper spent ~5e9 samples; we reach ~3e6 an hour). Our generated library knows, for every one of
its shots, where and when the racket met the ball, so the policy can first copy it:

1. expert actions: each generated rally (or each return point of a dataset, `--demonstrations`,
   e.g. the library corrected by the tracker) is followed through the MVAE by the latents of
   `tennislab.embedding.inversion.fit_latents` (closed loop: each frame decoded from the previous
   decoded one), with the clip's own wrist and elbow angles as the three corrections;
2. balls: for each of the player's groundstrokes, a ball of the launcher's own distribution,
   moved across the court (flight is the same everywhere on the court, bar the net, which it
   must still clear) so that it meets the replayed racket head at the moment of contact: the
   kinematic head, or the one the physics world swings when the tracker follows the replay
   (`--meet-in physics` / `each`);
3. hindsight targets: the demonstration is played once in the tennis environment to see where
   each returned ball lands and with which spin, then again with that landing as the asked target,
   so every observation agrees with what its action achieves;
4. behaviour cloning: the actor regresses the expert's actions (observation normalisation fitted to
   the demonstrations) and the critic their discounted returns (then DAgger rounds, below);
5. own-play rounds (`--self-rounds`): the cloned policy plays launcher balls, misses most, and
   its own swings become demonstrations: each is met by a ball moved to where its racket was
   (2.) with a hindsight target (3.), and the policy clones itself on them. The demonstrations'
   balls are only those some library swing met; these are the ones its own play comes to. The
   result is an ordinary PPO checkpoint (`latest.pt`) that `tennislab control train --init-from` fine-tunes and
   `tennislab eval` measures.
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path
from typing import Literal, Optional, Protocol

import numpy as np
import torch
from tqdm import tqdm

from tennislab.config import to_dict, write_resolved_config
from tennislab.control.aiming import AimChoice, AimRules, offset_actions, playable, search
from tennislab.control.balls import BallRound, swept_heads
from tennislab.control.character import KinematicCharacter
from tennislab.control.env import TaskConfig, TennisEnv, launch_tracks, stage_task
from tennislab.control.physics import require_tracker
from tennislab.control.train import embedding_path
from tennislab.court.geometry import net_height
from tennislab.embedding.features import pose_features
from tennislab.embedding.inversion import best_latent, fit_latents
from tennislab.embedding.rollout import MotionEmbedding
from tennislab.errors import UserError
from tennislab.humanoid.skeleton import joint_offsets
from tennislab.io import write_json
from tennislab.motion.clip import MotionClip
from tennislab.motion.dataset import load_dataset
from tennislab.motion.generator import generate_clips
from tennislab.motion.generator.assemble import Swings
from tennislab.physics.launcher import Launch, sample_launches
from tennislab.rl.ppo import LATEST, PPOConfig, Trainer
from tennislab.rl.vecenv import RslVecEnv, policy_observation
from tennislab.sim.world import ball_flight

NEVER = 1 << 30
"""launch frame of 'no more balls'"""


@dataclasses.dataclass(frozen=True)
class MeetingRules:
    """How far a launcher ball may be moved to meet a demonstrated contact."""

    height_tolerance_m: float = 0.03
    max_shift_x_m: float = 3.0
    max_shift_y_m: float = 1.5
    net_clearance_m: float = 0.05
    """the moved ball's bottom must pass this far above the net"""
    settle_frames: int = 8
    """a ball is launched at least this many frames after the player's previous contact"""


@dataclasses.dataclass(frozen=True)
class RestoreRules:
    """The per-contact solve of `restore_contact_aim`."""

    iterations: int = 150
    lr: float = 0.02
    chord_weight: float = 3.0
    """weight of the head's chord through the contact step, relative to its length. Chord 3 : face 1
    landed the most aimed returns in (rh1, 30 min, 299 contacts: 11 % against 3 % copied; 6 % at
    1 : 1, 1 % at 1 : 3, 9 % at 10 : 1; a throwaway probe, not kept, 2026-12-19; the 11 % is the
    `expert_in_rate` of `control pretrain --restore-aim`'s summary.json)"""
    face_weight: float = 1.0
    """weight of the racket's orientation at both ends of the step (1 - cos^2 of half the angle)"""
    stay_weight: float = 0.01
    """pull toward the clip's own corrections (action units), so an unconstrained direction stays put"""


@dataclasses.dataclass
class PretrainArgs:
    out: Path
    """run folder: latest.pt (a PPO checkpoint), summary.json, config.json"""
    style: str = "rh1"
    embedding: Optional[Path] = None
    """motion VAE (default: the style's shipped one)"""
    minutes: float = 30.0
    """generated rallies to demonstrate (serve points are left out: episodes start in a ready pose)"""
    demonstrations: Optional[Path] = None
    """a motion dataset of this style's return points to demonstrate instead of generating them,
    e.g. the generated library corrected by the tracker (`tennislab imitate correct`) for an MVAE
    trained on corrected motion; each clip is cut before its first invalid frame"""
    seed: int = 0
    swings: Swings = "keyed"
    """the generator's swings (tennislab.motion.generator.aim): use the ones the MVAE was trained on"""
    episode_frames: int = 300
    """demonstrations are cut to one episode"""
    fit_iterations: int = 12
    """optimiser steps per frame of the latent fit"""
    fit_batch: int = 128
    epochs: int = 60
    dagger_rounds: int = 3
    """rounds of DAgger after the first cloning: the cloned policy plays the demonstrations (mixed
    with the expert, whose share halves each round) and every state it visits is labelled with the
    expert's action there; a policy cloned from the expert's states alone drifts off them"""
    dagger_epochs: int = 20
    physics_dagger_rounds: int = 0
    """further DAgger rounds in the physics world, after the kinematic ones: the low-level tracker
    follows the character in MuJoCo and the policy sees the simulated body (paper section 7), as
    `tennislab eval --world physics` plays it. A clone of kinematic-world states alone meets
    simulated ones it never saw (velocities of a body lagging its target) and answers them with
    latents far outside the MVAE's prior; these rounds label those states too"""
    self_rounds: int = 0
    """own-play rounds after DAgger: the policy plays `self_episodes` episodes of launcher balls
    in `self_world`, every swing (its motion phase passing pi) gets a ball moved to meet its racket
    and a hindsight target, and the policy is cloned on its own actions there, with everything
    before (`before_self.pt` keeps the policy as it was)"""
    self_episodes: int = 128
    self_world: Literal["kinematic", "physics"] = "physics"
    tracker: Path = Path("models/imitation/policy.pt")
    """the low-level policy of the physics rounds"""
    batch_size: int = 512
    lr: float = 1e-3
    held_out_fraction: float = 0.1
    launch_pool: int = 4096
    """launcher balls to choose each demonstrated ball from"""
    rules: MeetingRules = dataclasses.field(default_factory=MeetingRules)
    aim: bool = False
    """search the corrections and timing at each contact so the return lands in the court
    (tennislab.control.aiming; off: the clips' own swings, whose returns 1-3 % land in). Measured
    on 30 min of rh1 / lh2 rallies: the aimed demonstrations land 89 % / 81 % in, but the cloned
    policy hits fewer balls (protocol hit rate 0.14 / 0.19 against 0.23 / 0.30 without aim) and
    lands no more in (0 / 0.001): a 0.03 rad error in the corrections halves the aimed in-rate and a
    frame of timing error leaves none (scripts/aim_sensitivity.py), far finer than cloning
    reproduces. Hence off by default."""
    aim_rules: AimRules = dataclasses.field(default_factory=AimRules)
    restore_aim: bool = False
    """solve the corrections of every contact step so the replayed racket's chord and orientation
    are the clip's (restore_contact_aim) instead of copying the clip's wrist and elbow angles.
    Measured on rh1 (30 min): the demonstrations land 11 % in instead of 3 %, but the clone hits
    0.28 of the protocol's balls and lands 0.008 in, against 0.34 and 0.007 without: off by default"""
    restore_rules: RestoreRules = dataclasses.field(default_factory=RestoreRules)
    meet_in: Literal["kinematic", "physics", "each"] = "kinematic"
    """which racket the demonstrated balls are moved to meet: the kinematic replay's, the one the
    physics world swings when the tracker follows that replay, or each world's own (the kinematic
    rounds meet the kinematic racket, the physics rounds the simulated one, and the first cloning
    learns from both worlds' plays). Measured on 5 min of rh1, the simulated head is 0.76 m
    (median) from the kinematic one at contact, and 0.56 m even at the best time shift: balls met
    kinematically are missed in physics even when the expert plays, so the physics DAgger rounds
    never see a hit. "physics" plays the hindsight-target passes there (both need --tracker)"""
    torch_threads: int = 1
    ppo: PPOConfig = dataclasses.field(default_factory=lambda: PPOConfig(schedule="fixed", hidden_dims=(512, 256)))
    """the network of the PPO stages that fine-tune the result"""
    progress_bar: bool = True


# -- expert actions -------------------------------------------------------------------------------

@dataclasses.dataclass
class Expert:
    """Demonstrated episodes, padded to one length T: B clips."""

    start: torch.Tensor        # (B, 288) the first frame's features
    target: torch.Tensor       # (B, T + 1, 288) the clip's frames (padded by holding the last)
    actions: torch.Tensor      # (B, T, latent + 3)
    valid: torch.Tensor        # (B, T) steps inside the clip
    racket: torch.Tensor       # (B, T + 1, 3) replayed racket head centre per frame (0: start)
    contacts: list[list[int]]  # per clip: frames (after that many steps) of its groundstroke contacts
    root_error_m: float
    """mean distance of the replayed root from the clip's"""
    root: torch.Tensor         # (B, T + 1, 3) the replay's root per frame
    rotations: torch.Tensor    # (B, T + 1, 24, 4) and its local rotations


def replay(embedding: MotionEmbedding, task: TaskConfig, start: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """The kinematic character driven by `actions` (B, T, A) from `start` (B, 288): per frame
    (0: start) the racket head centre (B, T + 1, 3), the root and the local rotations."""
    character = KinematicCharacter(embedding, len(start), task.character)
    character.reset(torch.arange(len(start)), start)
    latent = embedding.latent_dim
    frames = [character.frame]
    for t in range(actions.shape[1]):
        frames.append(character.step(actions[:, t, :latent], actions[:, t, latent:]))
    return tuple(torch.stack([getattr(f, name) for f in frames], 1) for name in ("racket_centre", "root_pos", "rotations"))


def expert_actions(embedding: MotionEmbedding, task: TaskConfig, clips: list[MotionClip], iterations: int, batch: int,
                   progress: bool = True) -> Expert:
    """Latents and corrections that replay `clips` (each at least 3 frames), and the racket path they give."""

    if task.character.corrections != "overwrite":
        raise UserError("demonstrations give the corrections as joint angles: use corrections='overwrite'")
    offsets = torch.as_tensor(joint_offsets(embedding.shape), dtype=torch.float32)
    frames = min(max(len(c.root_pos) for c in clips), task.episode_frames + 2)
    feats, rots, valid = [], [], []
    for clip in clips:
        n = min(len(clip.root_pos), frames)
        pad = np.r_[np.arange(n), np.full(frames - n, n - 1)]
        root = torch.as_tensor(clip.root_pos[pad], dtype=torch.float32)
        rot = torch.as_tensor(clip.rotations[pad], dtype=torch.float32)
        f = pose_features(root, rot, offsets, clip.fps)
        f[n - 1:, 3:6] = 0.0  # the held last frame stands still
        feats.append(f)
        rots.append(rot[2:])
        valid.append(torch.arange(frames - 2) < n - 2)
    feats, rots, valid = torch.stack(feats), torch.stack(rots), torch.stack(valid)
    latents, root_err = [], []
    chunks = range(0, len(clips), batch)
    for i in tqdm(chunks, desc="latent fit", unit="batch", disable=not progress):
        fit = fit_latents(embedding, feats[i:i + batch], iterations=iterations, latent_clip=task.character.latent_clip)
        latents.append(fit.latents)
        root_err.append(fit.root_error_m[valid[i:i + batch]])
    latents = torch.cat(latents)
    corrections = KinematicCharacter(embedding, 1, task.character).corrections_of(rots)
    actions = torch.cat([latents, corrections], -1)
    racket, root, rotations = replay(embedding, task, feats[:, 0], actions)
    # Clip frame c is reached after c - 1 steps (the features start at clip frame 1).
    contacts = [[c.frame - 1 for c in clip.contacts if c.own and c.stroke != "serve" and 2 <= c.frame - 1 < frames - 1]
                for clip in clips]
    return Expert(start=feats[:, 0], target=feats, actions=actions, valid=valid, racket=racket, contacts=contacts,
                  root_error_m=float(torch.cat(root_err).mean()), root=root, rotations=rotations)


def restore_contact_aim(embedding: MotionEmbedding, task: TaskConfig, expert: Expert, clips: list[MotionClip],
                        rules: RestoreRules = RestoreRules()) -> tuple[Expert, dict]:
    """The demonstrations with the three corrections of both frames of every contact step solved
    so the replayed racket's chord through the step and its orientation at both ends are the
    clip's. Why: the replay's arm is the MVAE's, not the clip's, so copying the clip's wrist and
    elbow angles leaves the racket's orientation off by a median 14 degrees and its chord by 24 %
    (rh1, 30 min, 299 contacts), and only 3 % of the aimed returns still land in; restored, 11 %
    do (chord 4 %, orientation 8 degrees). The corrections do not feed back into the MVAE, so
    each contact step is solved alone (batched Adam on the exact forward kinematics)."""
    latent = embedding.latent_dim
    entries = [(b, k) for b, ks in enumerate(expert.contacts) for k in ks if 2 <= k <= expert.actions.shape[1]]
    if not entries:
        return expert, {"contacts": 0}
    e = torch.as_tensor(entries)
    rows, ends = e[:, 0].repeat_interleave(2), torch.stack([e[:, 1] - 1, e[:, 1]], 1).reshape(-1)
    character = KinematicCharacter(embedding, 1, task.character)
    # The clip's own racket at replay frame j is its frame j + 1 (the features start at frame 1).
    pairs = list(zip(rows.tolist(), ends.tolist()))
    clip_root = torch.as_tensor(np.stack([clips[b].root_pos[j + 1] for b, j in pairs]), dtype=torch.float32)
    clip_rot = torch.as_tensor(np.stack([clips[b].rotations[j + 1] for b, j in pairs]), dtype=torch.float32)
    want = character.body_frame(clip_root, clip_rot, torch.zeros(len(rows)), None)
    want_chord = (want.racket_centre[1::2] - want.racket_centre[0::2])
    chord_scale = want_chord.norm(dim=-1).clamp_min(0.05).pow(2)
    root, rotations = expert.root[rows, ends], expert.rotations[rows, ends]
    start = expert.actions[rows, ends - 1, latent:]
    x = start.clone().requires_grad_(True)
    opt = torch.optim.Adam([x], lr=rules.lr)

    def losses(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        head = character.body_frame(root, character.apply_corrections(rotations, x), torch.zeros(len(rows)), None)
        chord = head.racket_centre[1::2] - head.racket_centre[0::2]
        chord_err = (chord - want_chord).pow(2).sum(-1) / chord_scale
        face_err = (1.0 - (head.racket_quat * want.racket_quat).sum(-1).pow(2)).reshape(-1, 2).sum(-1)
        return chord_err, face_err, (x - start).pow(2).sum(-1).reshape(-1, 2).sum(-1)

    with torch.enable_grad():
        for _ in range(rules.iterations):
            chord_err, face_err, stay = losses(x)
            loss = rules.chord_weight * chord_err + rules.face_weight * face_err + rules.stay_weight * stay
            opt.zero_grad()
            loss.sum().backward()
            opt.step()
    with torch.no_grad():
        before = losses(start)
        after = losses(x)
    actions = expert.actions.clone()
    actions[rows, ends - 1, latent:] = character.corrections_of(character.apply_corrections(rotations, x.detach()))
    racket, root_all, rotations_all = replay(embedding, task, expert.start, actions)

    def degrees(face_err: torch.Tensor) -> torch.Tensor:
        """The rotation angle at one end, from the sum of both ends' 1 - cos^2(angle / 2)."""
        return torch.rad2deg(2.0 * torch.asin((face_err / 2.0).clamp(0, 1).sqrt()))

    stats = {"contacts": len(entries),
             "chord_relative_error": {"before": float(before[0].sqrt().median()), "after": float(after[0].sqrt().median())},
             "face_error_deg": {"before": float(degrees(before[1]).median()), "after": float(degrees(after[1]).median())},
             "mean_change": float((actions - expert.actions)[rows, ends - 1, latent:].abs().mean())}
    return dataclasses.replace(expert, actions=actions, racket=racket, root=root_all, rotations=rotations_all), stats


# -- balls that meet the demonstrated contacts ----------------------------------------------------

@dataclasses.dataclass
class BallSchedule:
    """Per clip, the balls to launch: (B, K) launch frames (NEVER: none), pool rows, targets."""

    frame: np.ndarray
    ball: np.ndarray
    target: np.ndarray      # (B, K, 2), NaN: drawn by the task
    topspin: np.ndarray     # (B, K)
    contact: np.ndarray     # (B, K) which of the clip's demonstrated contacts the ball meets (-1: none)


def _crossing_height(track: np.ndarray, bounce_frame: np.ndarray, offsets_y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(P, Y) x and z of each ball when it crosses y = offsets_y (before its bounce)."""
    xs, zs = np.full((len(track), len(offsets_y)), np.nan), np.full((len(track), len(offsets_y)), np.nan)
    for p in range(len(track)):
        pre = track[p, : max(int(bounce_frame[p]), 2)]
        order = np.argsort(pre[:, 1])
        xs[p] = np.interp(offsets_y, pre[order, 1], pre[order, 0], left=np.nan, right=np.nan)
        zs[p] = np.interp(offsets_y, pre[order, 1], pre[order, 2], left=np.nan, right=np.nan)
    return xs, zs


@dataclasses.dataclass
class MeetingPool:
    """Launcher balls as `meeting_balls` looks them up: flown once, met by any number of contacts."""

    pool: Launch
    mid_step: np.ndarray  # (P, H/2, 3) every ball in the middle of each control step after its launch
    mid_z: np.ndarray     # (P, H/2) its height there, NaN until just after the bounce
    half_frame: np.ndarray  # (H/2,) the half frames (odd) of those mid-steps
    shift_y: np.ndarray   # (Y,) the grid of y shifts the net crossings are known for
    net_x: np.ndarray     # (P, Y) x and z of each ball where it crosses the net, moved by each y shift
    net_z: np.ndarray
    rules: MeetingRules
    ball_radius: float


def meeting_pool(pool: Launch, flight, fps: float, substeps: int, rules: MeetingRules, max_incoming_s: float) -> MeetingPool:
    """Fly `pool` at half control frames (the environment's own substeps) and find its net crossings."""
    if substeps % 2:
        raise UserError("demonstrations need an even number of physics substeps per control frame")
    half = launch_tracks(pool, flight, 2.0 * fps, max_incoming_s, substeps // 2)  # (P, H, 3) at half frames
    bounce_h = pool.bounce_time * 2.0 * fps
    grid = np.linspace(-rules.max_shift_y_m, rules.max_shift_y_m, 61)
    net_x, net_z = _crossing_height(half, bounce_h, -grid)
    h = np.arange(1, half.shape[1], 2)  # odd half frames: the middle of a control step
    mid_step = half[:, h]
    mid_z = np.where(h[None] > bounce_h[:, None] + 1, mid_step[..., 2], np.nan)
    return MeetingPool(pool=pool, mid_step=mid_step, mid_z=mid_z, half_frame=h, shift_y=grid, net_x=net_x, net_z=net_z,
                       rules=rules, ball_radius=flight.params.radius_m)


def meeting_balls(balls: MeetingPool, racket: np.ndarray, contacts: list[list[int]]) -> tuple[Launch, BallSchedule, int]:
    """Launcher balls moved to meet each demonstrated contact (per clip, frames reached after
    that many steps) halfway through its control step, where the racket head (B, T + 1, 3) per
    frame is; returns the moved balls (one per met contact), the schedule, and how many contacts
    got none."""
    pool, rules, grid, h = balls.pool, balls.rules, balls.shift_y, balls.half_frame
    mid_step, mid_z, net_x, net_z = balls.mid_step, balls.mid_z, balls.net_x, balls.net_z
    rows: list[tuple[int, int, int, np.ndarray, int]] = []  # (clip, launch frame, pool row, shift, contact index)
    missing = 0
    racket = np.asarray(racket, dtype=np.float64)
    for b, frames in enumerate(contacts):
        earliest = 1
        for j, k in enumerate(frames):
            meet = 0.5 * (racket[b, k - 1] + racket[b, k])
            launch = k - (h + 1) // 2
            cols = np.nonzero(launch >= earliest)[0]
            p_idx, c_idx = np.nonzero(np.abs(mid_z[:, cols] - meet[2]) < rules.height_tolerance_m)
            h_idx = cols[c_idx]
            d = meet[None, :2] - mid_step[p_idx, h_idx, :2]
            near = (np.abs(d[:, 0]) <= rules.max_shift_x_m) & (np.abs(d[:, 1]) <= rules.max_shift_y_m)
            p_idx, h_idx, d = p_idx[near], h_idx[near], d[near]
            if len(p_idx):
                g = np.clip(np.round((d[:, 1] + rules.max_shift_y_m) / (grid[1] - grid[0])).astype(int), 0, len(grid) - 1)
                top = net_z[p_idx, g] - balls.ball_radius - net_height(net_x[p_idx, g] + d[:, 0])
                clear = np.isfinite(top) & (top > rules.net_clearance_m)
                p_idx, h_idx, d = p_idx[clear], h_idx[clear], d[clear]
            if not len(p_idx):
                missing += 1
                continue
            best = int(np.argmin(np.abs(d).sum(1)))
            rows.append((b, int(launch[h_idx[best]]), int(p_idx[best]), d[best], j))
            earliest = k + rules.settle_frames
    picks = np.array([r[2] for r in rows], int)
    shifts = np.array([np.r_[r[3], 0.0] for r in rows]).reshape(-1, 3)
    moved = pool.take(picks)
    moved.pos += shifts
    moved.bounce_pos += shifts
    per_clip = np.bincount([r[0] for r in rows], minlength=len(contacts))
    k_max = max(int(per_clip.max(initial=0)), 1)
    b = len(contacts)
    schedule = BallSchedule(frame=np.full((b, k_max + 1), NEVER), ball=np.zeros((b, k_max + 1), int),
                            target=np.full((b, k_max + 1, 2), np.nan), topspin=np.ones((b, k_max + 1), bool),
                            contact=np.full((b, k_max + 1), -1))
    slot = np.zeros(b, int)
    for i, (b, frame, _, _, j) in enumerate(rows):
        schedule.frame[b, slot[b]], schedule.ball[b, slot[b]], schedule.contact[b, slot[b]] = frame, i, j
        slot[b] += 1
    return moved, schedule, missing


def contact_outcomes(embedding: MotionEmbedding, task: TaskConfig, expert: Expert, clips: np.ndarray, contacts: list[list[int]],
                     offsets: list[np.ndarray], balls: MeetingPool, window: tuple[float, ...]) -> tuple[list, list]:
    """Whether, and where, each contact's return lands when clip `clips[i]` meets its balls at
    frames `contacts[i]` with the corrections offset by `offsets[i]` (J, 3) over `window`.

    Exact, but only the contact is played: the swing arm's corrections do not feed back into the
    MVAE, so the replayed poses stay; the racket is recomputed on the four frames around each
    contact, the contact's ball (chosen as `meeting_balls` chooses) is flown from its launch to
    there, then through the three control steps about the contact against the swept head, as
    `TennisEnv` flies it. Returns per clip (J,) landed-in flags and (J, 2) landings (NaN: no ball
    or no bounce)."""
    fps, latent, steps = embedding.fps, embedding.latent_dim, expert.actions.shape[1]
    substeps = task.physics_hz // round(fps)
    character = KinematicCharacter(embedding, 1, task.character)
    lead = len(window) - 2
    racket = expert.racket[clips].double().numpy().copy()
    # The poses of frames k-2 .. k+1 about every contact, with the window's share of its offset.
    entries = [(i, j, k, f) for i, ks in enumerate(contacts) for j, k in enumerate(ks) if playable(k, steps)
               for f in range(k - 2, k + 2)]
    sizes = [len(ks) for ks in contacts]
    landed = [np.zeros(n, bool) for n in sizes]
    landing = [np.full((n, 2), np.nan) for n in sizes]
    if not entries:
        return landed, landing
    e = np.array(entries)
    rows, frames = clips[e[:, 0]], e[:, 3]
    share = torch.tensor(window, dtype=torch.float32)[torch.as_tensor(frames - 1 - e[:, 2] + lead)]
    offset = torch.as_tensor(np.stack([offsets[i][j] for i, j in e[:, :2]]), dtype=torch.float32)
    corrections = expert.actions[rows, frames - 1, latent:] + share[:, None] * offset
    rotations = character.apply_corrections(expert.rotations[rows, frames], corrections)
    head = character.body_frame(expert.root[rows, frames], rotations, torch.zeros(len(rows)), None)
    centres, quats = head.racket_centre.double().numpy(), head.racket_quat.double().numpy()
    racket[e[:, 0], frames] = centres
    flight = ball_flight(task.surface, task.physics_hz)
    moved, schedule, _ = meeting_balls(balls, racket, contacts)
    # Each met contact's ball, flown from its launch to the start of the step k-2 -> k-1.
    clip_i, slot = np.nonzero(schedule.contact >= 0)
    j = schedule.contact[clip_i, slot]
    k = np.array([contacts[i][jj] for i, jj in zip(clip_i, j)], int)
    keep = np.array([playable(kk, steps) for kk in k], bool)
    clip_i, slot, j, k = clip_i[keep], slot[keep], j[keep], k[keep]
    ball = schedule.ball[clip_i, slot]
    pos, vel, spin = moved.pos[ball].copy(), moved.vel[ball].copy(), moved.spin[ball].copy()
    dt = 1.0 / (fps * substeps)
    to_fly = (k - 2 - schedule.frame[clip_i, slot]) * substeps
    for n in range(int(to_fly.max(initial=0))):
        a = to_fly > n
        pos[a], vel[a], spin[a], _ = flight.step(pos[a], vel[a], spin[a], dt)
    m = len(k)
    flying = BallRound(m, flight, character.humanoid.racket.contact_head(flight.params), task.rules)
    root = expert.root[clips[clip_i]].double().numpy()
    flying.launch(np.ones(m, bool), pos, vel, spin, np.zeros((m, 2)), np.ones(m, bool), root[np.arange(m), k - 2, :2], np.zeros(m, int))
    # The four head poses of each met contact, in the entries' order (k-2 .. k+1).
    where = {(i, jj): n for n, (i, jj) in enumerate(zip(e[::4, 0], e[::4, 1]))}
    first = 4 * np.array([where[(i, jj)] for i, jj in zip(clip_i, j)], int)
    stroke = np.full(m, "forehand")
    for step in range(3):
        a, b = first + step, first + step + 1
        c, q = swept_heads(centres[a], quats[a], centres[b], quats[b], substeps)
        flying.estimate_returns(flying.fly_frame(c, q, dt, root[np.arange(m), k - 1 + step, :2], stroke))
    for n, (i, jj) in enumerate(zip(clip_i, j)):
        landed[i][jj] = flying.returned[n] and flying.estimated_in[n]
        landing[i][jj] = flying.estimated_bounce[n]
    return landed, landing


def aimed(embedding: MotionEmbedding, task: TaskConfig, expert: Expert, choice: AimChoice, window: tuple[float, ...]) -> Expert:
    """The demonstrations with the aim search's chosen contact frames and correction offsets."""
    actions = offset_actions(expert.actions, choice.contacts, choice.offsets, window, embedding.latent_dim)
    racket, root, rotations = replay(embedding, task, expert.start, actions)
    return dataclasses.replace(expert, actions=actions, racket=racket, contacts=choice.contacts, root=root, rotations=rotations)


class DemonstrationEnv(TennisEnv):
    """The tennis task replaying demonstrations: each environment starts at its clip's first frame
    and receives its scheduled balls (with scheduled targets where given)."""

    def __init__(self, embedding: MotionEmbedding, cfg: TaskConfig, start: torch.Tensor, pool: Launch, schedule: BallSchedule,
                 first_gaze: Optional[np.ndarray] = None) -> None:
        self.demo_start, self.schedule = start, schedule
        self.first_gaze = first_gaze
        """(N, 3) where each player looks in its first step (NaN: nowhere), for replays of play
        that looked at a ball then (the returned ball of a rally, another still in play); unset,
        at its own balls only"""
        self.cursor = np.zeros(len(start), int)
        super().__init__(embedding, cfg, pool)

    def launch_first(self) -> None:
        """Send every environment its first scheduled ball now, before any step (a replay of play
        taken just after a launch); its schedule's first frame is then 0."""
        self._launch(np.ones(self.num_envs, bool))

    def gaze_targets(self) -> np.ndarray:
        own = super().gaze_targets()
        if self.first_gaze is None:
            return own
        return np.where((self.balls.frame == 0)[:, None], self.first_gaze, own)

    def _start_features(self, envs: np.ndarray) -> torch.Tensor:
        return self.demo_start[torch.as_tensor(envs)].clone()

    def _first_launch(self, envs: np.ndarray) -> np.ndarray:
        self.cursor[envs] = 0
        return self.schedule.frame[envs, 0]

    def _next_balls(self, envs: np.ndarray):
        _, drawn, drawn_topspin, _ = super()._next_balls(envs)
        i = self.cursor[envs]
        given = self.schedule.target[envs, i]
        known = np.isfinite(given[:, 0])
        target = np.where(known[:, None], given, drawn)
        topspin = np.where(known, self.schedule.topspin[envs, i], drawn_topspin)
        self.cursor[envs] = np.minimum(i + 1, self.schedule.frame.shape[1] - 1)
        return self.schedule.ball[envs, i], target, topspin, self.schedule.frame[envs, self.cursor[envs]]


@dataclasses.dataclass
class Played:
    obs: torch.Tensor      # (B, T, D) before each step
    reward: torch.Tensor   # (B, T)
    outcome: dict          # per (clip, ball slot): hit, in, landing, topspin
    racket: Optional[torch.Tensor] = None  # (B, T + 1, 3) the played racket head centre per frame (0: start)


def play(env: DemonstrationEnv, expert: Expert) -> Played:
    """Step the demonstration environment through the expert's actions; what each ball did."""
    steps = expert.actions.shape[1]
    b, k = env.schedule.frame.shape
    landing = np.full((b, k, 2), np.nan)
    hit, landed_in, topspin = np.zeros((b, k), bool), np.zeros((b, k), bool), np.zeros((b, k), bool)
    obs, rewards, racket = [env.observe()], [], [env.player_frame.racket_centre.clone()]
    for t in range(steps):
        o, r, _, _, _ = env.step(expert.actions[:, t])
        rewards.append(r)
        racket.append(env.player_frame.racket_centre.clone())
        if t < steps - 1:
            obs.append(o)
        slot = env.balls_launched - 1
        has = slot >= 0
        rows, slots = np.nonzero(has)[0], slot[has]
        hit[rows, slots] = env.balls.returned[rows]
        landed_in[rows, slots] = env.balls.estimated_in[rows]
        topspin[rows, slots] = env.balls.estimated_topspin[rows]
        landing[rows, slots] = env.balls.estimated_bounce[rows]
    return Played(obs=torch.stack(obs, 1), reward=torch.stack(rewards, 1),
                  outcome={"hit": hit, "in": landed_in & hit, "landing": landing, "topspin": topspin}, racket=torch.stack(racket, 1))


def hindsight_play(embedding: MotionEmbedding, task: TaskConfig, expert: Expert, moved: Launch, schedule: BallSchedule) -> Played:
    """The expert's play with hindsight targets: pass 1 finds where each met ball goes, pass 2
    plays the same again, asked for exactly that (`schedule` keeps those targets)."""
    first = play(DemonstrationEnv(embedding, task, expert.start, moved, schedule), expert)
    good = first.outcome["in"]
    schedule.target[good] = first.outcome["landing"][good]
    schedule.topspin[good] = first.outcome["topspin"][good]
    return play(DemonstrationEnv(embedding, task, expert.start, moved, schedule), expert)


def dagger_round(trainer: Trainer, embedding: MotionEmbedding, task: TaskConfig, expert: Expert, pool: Launch,
                 schedule: BallSchedule, beta: float, iterations: int, generator: torch.Generator,
                 progress: bool = False) -> tuple[Played, torch.Tensor, float]:
    """The actor plays the demonstrations, each step overruled by the expert with probability
    `beta`; returns what was seen (observations, rewards), the expert's label for every visited
    state (the latent that best takes the character from where it is toward the clip's next
    frame, and the clip's corrections), and the share of scheduled balls hit."""
    env = DemonstrationEnv(embedding, task, expert.start, pool, schedule)
    actor = trainer.alg.actor
    actor.eval()
    latent = embedding.latent_dim
    obs, seen, labels, rewards = env.observe(), [], [], []
    for t in tqdm(range(expert.actions.shape[1]), desc=f"dagger (expert {beta:.2f})", unit="frame", disable=not progress):
        z = best_latent(embedding, env.character.rollout.condition, embedding.normalizer.normalize(expert.target[:, t + 1]),
                        iterations, latent_clip=task.character.latent_clip)
        label = torch.cat([z, expert.actions[:, t, latent:]], -1)
        with torch.no_grad():
            own = actor(policy_observation(obs))
        take = torch.rand(len(label), generator=generator) < beta
        seen.append(obs)
        labels.append(label)
        obs, reward, _, _, _ = env.step(torch.where(take[:, None], label, own))
        rewards.append(reward)
    shots = env.balls.take_finished()
    hit_rate = float(shots["hit"].mean()) if len(shots["hit"]) else 0.0
    return Played(obs=torch.stack(seen, 1), reward=torch.stack(rewards, 1), outcome={}), torch.stack(labels, 1), hit_rate


def contact_gap(expert: Expert, racket: torch.Tensor) -> float:
    """Median distance at the demonstrated contacts between the expert's kinematic racket head and
    `racket` (B, T + 1, 3), the same swing played elsewhere (the physics world)."""
    gaps = [float((racket[b, k] - expert.racket[b, k]).norm()) for b, frames in enumerate(expert.contacts) for k in frames]
    return float(np.median(gaps)) if gaps else float("nan")


def own_play(trainer: Trainer, embedding: MotionEmbedding, task: TaskConfig, episodes: int, steps: int, launch_pool: int,
             seed: int, progress: bool = False) -> tuple[Expert, float]:
    """The actor's play of `episodes` episodes of `steps` frames against launcher balls (the
    task's world, starts and ball distribution), as demonstrations whose contacts are the frames
    where the motion phase passes pi (a swing, whether it met the ball or not); and its hit rate."""
    env = TennisEnv(embedding, dataclasses.replace(task, num_envs=episodes, episode_frames=steps + 1, launch_pool=launch_pool,
                                                   seed=seed, max_balls=None, serve_fraction=0.0))
    actor = trainer.alg.actor
    actor.eval()
    obs = env.observe()
    kin = [env.character.frame]
    racket, actions = [env.player_frame.racket_centre.clone()], []
    for _ in tqdm(range(steps), desc="own play", unit="frame", disable=not progress):
        with torch.no_grad():
            action = actor(policy_observation(obs))
        obs, *_ = env.step(action)
        actions.append(action)
        kin.append(env.character.frame)
        racket.append(env.player_frame.racket_centre.clone())
    phase = torch.stack([f.phase for f in kin], 1)
    passed = (phase[:, :-1] < math.pi) & (phase[:, 1:] >= math.pi) & (phase[:, 1:] - phase[:, :-1] < math.pi)
    contacts = [[k for k in (torch.nonzero(row)[:, 0] + 1).tolist() if 2 <= k < steps] for row in passed]
    shots = env.balls.take_finished()
    own = Expert(start=kin[0].features.clone(), target=torch.stack([f.features for f in kin], 1), actions=torch.stack(actions, 1),
                 valid=torch.ones(episodes, steps, dtype=torch.bool), racket=torch.stack(racket, 1), contacts=contacts,
                 root_error_m=0.0, root=torch.stack([f.root_pos for f in kin], 1), rotations=torch.stack([f.rotations for f in kin], 1))
    return own, float(shots["hit"].mean()) if len(shots["hit"]) else 0.0


def discounted(reward: torch.Tensor, valid: torch.Tensor, gamma: float) -> torch.Tensor:
    """(B, T) returns of each step to the end of its demonstration."""
    out = torch.zeros_like(reward)
    running = torch.zeros(reward.shape[0])
    for t in range(reward.shape[1] - 1, -1, -1):
        running = torch.where(valid[:, t], reward[:, t] + gamma * running, 0.0)
        out[:, t] = running
    return out


# -- the command ----------------------------------------------------------------------------------

def demonstration_task(args: PretrainArgs, num_envs: int) -> TaskConfig:
    return stage_task(3, num_envs=num_envs, episode_frames=args.episode_frames + 1, launch_pool=1, stagger_episodes=False,
                      terminate_on_fall=False, seed=args.seed)


@dataclasses.dataclass
class LabelledStates:
    """Everything cloned so far, one row per labelled state: what was observed, the action it is
    labelled with, its discounted return, and whether its clip (episode) is held out."""

    obs: torch.Tensor = dataclasses.field(default_factory=lambda: torch.zeros(0))
    actions: torch.Tensor = dataclasses.field(default_factory=lambda: torch.zeros(0))
    returns: torch.Tensor = dataclasses.field(default_factory=lambda: torch.zeros(0))
    held_out: torch.Tensor = dataclasses.field(default_factory=lambda: torch.zeros(0, dtype=torch.bool))

    def add(self, played: Played, actions: torch.Tensor, valid: torch.Tensor, held: torch.Tensor, gamma: float) -> torch.Tensor:
        """Append the valid steps (B, T) of a play with their labels (B, T, A); `held` (B,) per
        clip. Returns the mask of the rows just added."""
        rows = (played.obs[valid], actions[valid], discounted(played.reward, valid, gamma)[valid], held[:, None].expand_as(valid)[valid])
        old = len(self.held_out)
        for name, new in zip(("obs", "actions", "returns", "held_out"), rows):
            setattr(self, name, new if old == 0 else torch.cat([getattr(self, name), new]))
        added = torch.zeros(len(self.held_out), dtype=torch.bool)
        added[old:] = True
        return added


class FitSettings(Protocol):
    """What `clone` reads of a command's arguments (pretrain's, refine's)."""

    lr: float
    batch_size: int
    seed: int
    progress_bar: bool


def clone(trainer: Trainer, data: LabelledStates, args: FitSettings, epochs: int, new_rows: torch.Tensor) -> dict:
    """Fit the trainer's actor to the actions and its critic to the returns (observation
    normalisation updated with `new_rows`); returns the last epoch's losses."""
    obs, actions, returns, held_out = data.obs, data.actions, data.returns, data.held_out
    actor, critic = trainer.alg.actor, trainer.alg.critic
    train = ~held_out
    for model in (actor, critic):
        model.train()
        model.update_normalization(policy_observation(obs[new_rows & train]))
    params = list(actor.mlp.parameters()) + list(critic.mlp.parameters())
    opt = torch.optim.Adam(params, lr=args.lr)
    rows = torch.nonzero(train)[:, 0]
    scale = returns[train].std().clamp_min(1e-6)
    generator = torch.Generator().manual_seed(args.seed)
    history = []
    for epoch in tqdm(range(epochs), desc="clone", unit="epoch", disable=not args.progress_bar):
        order = rows[torch.randperm(len(rows), generator=generator)]
        for i in range(0, len(order), args.batch_size):
            idx = order[i:i + args.batch_size]
            td = policy_observation(obs[idx])
            action_loss = (actor(td) - actions[idx]).pow(2).mean()
            value_loss = ((critic(td)[:, 0] - returns[idx]) / scale).pow(2).mean()
            opt.zero_grad()
            (action_loss + 0.1 * value_loss).backward()
            opt.step()
        with torch.no_grad():
            td = policy_observation(obs[held_out])
            history.append({"epoch": epoch, "train_action_mse": float(action_loss),
                            "held_out_action_mse": float((actor(td) - actions[held_out]).pow(2).mean()) if held_out.any() else float("nan")})
    return history[-1] | {"epochs": epochs, "rows": int(train.sum())}


@dataclasses.dataclass
class Demonstrations:
    """A pretrain run's generated return points, replayed through the MVAE, and the launcher balls
    that can be moved to meet their contacts."""

    clips: list[MotionClip]
    task: TaskConfig
    expert: Expert
    balls: MeetingPool


def return_points(args: PretrainArgs) -> list[MotionClip]:
    """The clips to demonstrate: the return points (not serves: episodes start in a ready pose)
    of `args.demonstrations`, or of `args.minutes` of generated rallies (seed `args.seed`)."""
    if args.demonstrations is None:
        source, where = generate_clips(args.style, args.minutes, args.seed, args.swings), "were generated: raise --minutes"
    else:
        dataset = load_dataset(args.demonstrations)
        styles = {e.style for e in dataset.entries}
        if styles != {args.style}:
            raise UserError(f"{args.demonstrations} holds {', '.join(sorted(styles)) or 'no'} motion, not only {args.style}")
        source, where = (valid_lead(c) for c in dataset.clips()), f"are in {args.demonstrations}"
    clips = [c for c in source if "_return_" in c.meta.get("name", "") and len(c.root_pos) >= 3]
    if not clips:
        raise UserError(f"no return points {where}")
    return clips


def valid_lead(clip: MotionClip) -> MotionClip:
    """The clip up to its first invalid frame (a corrected clip marks each fall and the motion before it)."""
    invalid = np.flatnonzero(~clip.valid)
    return clip.slice(0, int(invalid[0])) if len(invalid) else clip


def demonstrations(embedding: MotionEmbedding, args: PretrainArgs) -> Demonstrations:
    """The return points to demonstrate, replayed through the MVAE, and the launcher balls to meet them."""
    clips = return_points(args)
    task = demonstration_task(args, len(clips))
    expert = expert_actions(embedding, task, clips, args.fit_iterations, args.fit_batch, args.progress_bar)
    flight = ball_flight(task.surface, task.physics_hz)
    launch_cfg = dataclasses.replace(task.launch, physics_dt=1.0 / task.physics_hz, toward=-1)
    source = sample_launches(args.launch_pool, np.random.default_rng(args.seed), launch_cfg, flight)
    balls = meeting_pool(source, flight, embedding.fps, task.physics_hz // round(embedding.fps), args.rules, task.rules.max_incoming_s)
    return Demonstrations(clips=clips, task=task, expert=expert, balls=balls)


def run(args: PretrainArgs) -> dict:
    if (args.out / LATEST).exists():
        raise UserError(f"{args.out} already holds a checkpoint; choose a new --out")
    if (args.demonstrations is None and args.minutes <= 0) or args.episode_frames < 2 or args.epochs < 1 or args.fit_iterations < 1:
        raise UserError("minutes, episode_frames, epochs and fit_iterations must be positive")
    if args.dagger_rounds < 0 or args.physics_dagger_rounds < 0 or args.self_rounds < 0 or args.self_episodes < 1:
        raise UserError("dagger_rounds, physics_dagger_rounds and self_rounds must be zero or more, self_episodes positive")
    if args.physics_dagger_rounds or args.meet_in != "kinematic" or (args.self_rounds and args.self_world == "physics"):
        require_tracker(args.tracker)
    began = time.perf_counter()
    torch.set_num_threads(args.torch_threads)
    embedding_file = args.embedding or embedding_path(args.style)
    embedding = MotionEmbedding.load(embedding_file)
    if embedding.style != args.style:
        raise UserError(f"{embedding_file} is a {embedding.style} motion VAE, not {args.style}")
    demos = demonstrations(embedding, args)
    clips, task, expert, balls = demos.clips, demos.task, demos.expert, demos.balls
    aim_stats = {}
    if args.restore_aim:
        expert, restored = restore_contact_aim(embedding, task, expert, clips, args.restore_rules)
        aim_stats["restore_aim"] = restored
    if args.aim:
        window = args.aim_rules.window
        choice = search(lambda c, k, o: contact_outcomes(embedding, task, expert, c, k, o, balls, window),
                        expert.contacts, expert.actions.shape[1], task, args.aim_rules, np.random.default_rng(args.seed), args.progress_bar)
        expert = aimed(embedding, task, expert, choice, window)
        aim_stats["aim"] = choice.stats()
    physics_task = dataclasses.replace(task, world="physics", tracker=str(args.tracker))
    tasks = {"kinematic": task, "physics": physics_task}
    # Per world: the launcher balls moved to meet that world's racket, their schedule, contacts left without one.
    plans = {"kinematic": meeting_balls(balls, expert.racket.numpy(), expert.contacts)}
    meeting = {}
    if args.meet_in != "kinematic":
        # The simulated swing, with balls about where they will be (the head turns to watch them).
        simulated = play(DemonstrationEnv(embedding, physics_task, expert.start, *plans["kinematic"][:2]), expert).racket
        plans["physics"] = meeting_balls(balls, simulated.numpy(), expert.contacts)
        meeting = {"racket_gap_at_contact_m": contact_gap(expert, simulated)}
    if args.meet_in == "physics":
        plans["kinematic"] = plans["physics"]
    played_in = ["kinematic", "physics"] if args.meet_in == "each" else ["physics" if args.meet_in == "physics" else "kinematic"]
    stats = {
        "clips": len(clips), "frames": int(expert.valid.sum()), "contacts": int(sum(len(c) for c in expert.contacts)),
        "replay_root_error_m": expert.root_error_m, "meet_in": args.meet_in, **meeting,
    } | aim_stats
    ppo = args.ppo
    held = torch.as_tensor(np.random.default_rng(args.seed).random(len(clips)) < args.held_out_fraction)
    mask = expert.valid
    data = LabelledStates()
    for world in played_in:
        moved, schedule, missing = plans[world]
        played = hindsight_play(embedding, tasks[world], expert, moved, schedule)
        scheduled = schedule.frame < NEVER
        name = "" if world == "kinematic" else "physics_"
        stats |= {f"{name}balls_met": int(scheduled.sum()), f"{name}contacts_without_ball": missing,
                  f"expert_{name}hit_rate": float(played.outcome["hit"][scheduled].mean()) if scheduled.any() else 0.0,
                  f"expert_{name}in_rate": float(played.outcome["in"][scheduled].mean()) if scheduled.any() else 0.0}
        data.add(played, expert.actions, mask, held, ppo.gamma)
    net_task = stage_task(3)
    trainer = Trainer(RslVecEnv(TennisEnv(embedding, dataclasses.replace(net_task, num_envs=2, launch_pool=4))), ppo, args.out, seed=args.seed,
                      meta={"task": "tennis", "stage": 3, "style": embedding.style, "embedding": str(embedding_file),
                            "env": to_dict(net_task),
                            "pretrained": f"behaviour cloning of {args.demonstrations or 'generated'} demonstrations, balls met in {args.meet_in}"})
    losses = [clone(trainer, data, args, args.epochs, torch.ones(len(data.obs), dtype=torch.bool))]
    generator = torch.Generator().manual_seed(args.seed)
    rounds = [("kinematic", 0.5 ** (r + 1)) for r in range(args.dagger_rounds)]
    rounds += [("physics", 0.5 ** (r + 1)) for r in range(args.physics_dagger_rounds)]
    for r, (world, beta) in enumerate(rounds):
        moved, schedule, _ = plans.get(world, plans["kinematic"])
        seen, labels, hit_rate = dagger_round(trainer, embedding, tasks[world], expert, moved, schedule, beta, args.fit_iterations,
                                              generator, args.progress_bar)
        new_rows = data.add(seen, labels, mask, held, ppo.gamma)
        losses.append(clone(trainer, data, args, args.dagger_epochs, new_rows)
                      | {"round": r + 1, "world": world, "expert_share": beta, "played_hit_rate": hit_rate})
    if args.self_rounds:
        args.out.mkdir(parents=True, exist_ok=True)
        trainer.save(args.out / "before_self.pt")
    rng = np.random.default_rng(args.seed + 1)  # which own-play episodes are held out
    for r in range(args.self_rounds):
        world = args.self_world
        own, launcher_hit_rate = own_play(trainer, embedding, tasks[world], args.self_episodes, expert.actions.shape[1],
                                          args.launch_pool, args.seed + 1000 * (r + 1), args.progress_bar)
        moved, schedule, missing = meeting_balls(balls, own.racket.numpy(), own.contacts)
        round_stats = {"round": len(rounds) + r + 1, "world": world, "own_play": True, "launcher_hit_rate": launcher_hit_rate,
                       "swings": int(sum(len(c) for c in own.contacts)), "swings_without_ball": missing,
                       "own_frames": own.valid.numel()}
        scheduled = schedule.frame < NEVER
        if not scheduled.any():
            losses.append(round_stats | {"rows": int((~data.held_out).sum()), "cloned": False})
            continue
        played = hindsight_play(embedding, dataclasses.replace(tasks[world], num_envs=args.self_episodes), own, moved, schedule)
        held_own = torch.as_tensor(rng.random(len(own.start)) < args.held_out_fraction)
        new_rows = data.add(played, own.actions, own.valid, held_own, ppo.gamma)
        losses.append(clone(trainer, data, args, args.dagger_epochs, new_rows) | round_stats
                      | {"cloned": True, "relabelled_hit_rate": float(played.outcome["hit"][scheduled].mean())})
    moved, schedule, _ = plans["kinematic"]
    _, _, own_hit_rate = dagger_round(trainer, embedding, task, expert, moved, schedule, 0.0, 1, generator)
    stats["cloned_policy_hit_rate"] = own_hit_rate
    if args.physics_dagger_rounds or args.meet_in != "kinematic":
        moved, schedule, _ = plans.get("physics", plans["kinematic"])
        _, _, stats["cloned_policy_physics_hit_rate"] = dagger_round(trainer, embedding, physics_task, expert, moved, schedule, 0.0, 1, generator)
    args.out.mkdir(parents=True, exist_ok=True)
    trainer.progress.wall_s = time.perf_counter() - began
    trainer.save(args.out / LATEST)
    write_resolved_config(args, args.out)
    summary = {"demonstrations": stats, "clone": losses, "samples": int(len(data.obs)), "wall_s": round(time.perf_counter() - began, 1)}
    losses = [c for c in losses if "held_out_action_mse" in c][-1]
    write_json(args.out / "summary.json", summary)
    world = "" if played_in[0] == "kinematic" else "physics_"
    print(f"{stats['clips']} demonstrations, {stats['frames']} frames, {stats[world + 'balls_met']} balls met of {stats['contacts']} contacts; "
          f"expert hit {stats[f'expert_{world}hit_rate']:.2f}, in {stats[f'expert_{world}in_rate']:.2f} ({played_in[0]} world); "
          f"cloned policy hit {own_hit_rate:.2f}, "
          f"held-out action MSE {losses['held_out_action_mse']:.3f}; wrote {args.out / LATEST}")
    return summary

