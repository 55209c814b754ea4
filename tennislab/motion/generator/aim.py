"""Aimed swings: at each groundstroke's contact, the racket face and the head's path are chosen so
that a typical incoming ball goes back deep into the far court with the stroke's spin.

The key-pose solver puts the head on the ball with a wanted face. Between the keys the swing is a
cubic, so its velocity at contact follows from the neighbouring keys alone. Measured with
`scripts/swing_returns.py --swings keyed` (4 min of rh1, seed 0):
- the head then crosses its face at a median of about 70 degrees;
- the face turns about 50 degrees a frame through contact;
- a typical ball met there goes into the net or the player's own half (1 % lands in).

With `swings="aimed"`, once the keys are solved:
1. Face search. For each contact, a grid over the face's yaw and elevation picks the face whose
   return of NOMINAL_INCOMING lands nearest a target drawn deep in the far court. The head is
   taken to move at the swing's own speed along the stroke's path: PATH_ANGLE_DEG above the face
   normal, in its vertical plane. The return comes from sphere_impact with the racket's effective
   head mass, then forecast_shot.
2. The contact keys are solved again with that face, held FACE_WEIGHT times more firmly.
3. The swing's tangent at each contact key (its joint-angle velocities) is steered by least
   squares, so that the head moves along the path at the same speed and the face turns slowly.
The contact key also moves half a frame earlier. The controller's demonstrations meet the ball
halfway through the control step that ends on the contact frame, so the designed contact should
be there too.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from tennislab.humanoid.racket import RacketConfig, dominant_wrist, racket_frame_in_wrist
from tennislab.humanoid.skeleton import JOINT_INDEX, NUM_JOINTS, joint_offsets
from tennislab.kinematics.fk import forward_kinematics
from tennislab.kinematics.rotations import matrix_to_quat, quat_apply, quat_multiply
from tennislab.motion.generator.plan import FPS
from tennislab.motion.generator.poses import KeyBatch, RacketPoints, local_rotations, racket_world, solve_key_poses
from tennislab.physics.ball import BallParams
from tennislab.physics.forecast import forecast_shot
from tennislab.physics.racket import swept_racket_hit
from tennislab.physics.surface import sphere_impact
from tennislab.sim.world import ball_flight

NOMINAL_INCOMING = np.array([0.0, -13.0, 2.5])
"""m/s: the launcher's typical ball as it rises from its bounce through hitting height (0.7-1.1 m).
`scripts/swing_returns.py` reports the launcher's own (2026-12-18, 2-core CPU sandbox): median
(-0.4, -12.6, 2.6), p10-p90 y -14.6 to -10.9, z 1.6 to 3.7"""
PATH_ANGLE_DEG = {"forehand": 25.0, "backhand": 25.0, "slice": -15.0}
"""the head's path above (+) or below the face normal at contact: low to high for topspin, high to
low for the slice (coaching figures: a 20-30 degree rising path for topspin drives)"""
TARGET_X = (-3.0, 3.0)
TARGET_Y = (6.5, 10.5)
"""where in the far court an aimed return is meant to bounce: beyond the service line"""
HEAD_SPEED_MAX = {"forehand": 24.0, "backhand": 24.0, "slice": 18.0}
"""m/s: the fastest chord an aimed head crosses the contact step at; a swing whose keys would pass
faster is slowed to it. With the racket's effective head mass a 24 m/s head returns the nominal
ball at about 35 m/s, the men's average forehand (facts.md); pros' heads peak at 33 m/s, but
off the strings' centre and through a longer contact than our impulse. A faster slice floats long."""
NET_MARGIN_M = 0.6
"""a return passing lower than this over the net costs 4 m of miss per metre short: a face that
just skims the cord would send the ball into it at the smallest error"""
FACE_WEIGHT = 20.0
"""how much more firmly the second solve holds the chosen face than the first holds the template's"""
STEERED_JOINTS = ("Torso", "Spine", "Chest", "R_Shoulder", "R_Elbow", "R_Wrist")
"""joints whose angle velocities at contact may be steered (and the pelvis yaw)"""
FACE_TURN_WEIGHT = 0.02
"""weight of the face's turning rate (1/s) against the path's miss (m/s) in the steering"""
STEER_DAMPING = 0.01
"""weight of the change of each joint-angle velocity (rad/s) in the steering"""

CHORD_ITERATIONS = 5
"""Gauss-Newton corrections of the steered tangents toward the wanted chord and face at the touch"""
TOUCH_FACE_WEIGHT = 1000.0
"""weight of the face's miss at the touch (unit vector) against the chord's (m/s): 1 degree ~ 0.5 m/s"""
CALIBRATION_ROUNDS = 2
"""rounds of turning the face by the return's direction error in the environment's swept test"""
SEARCH_LEVELS = 5
"""the face grid's refinements, each halving its spacing (finest: 0.3 degrees of elevation)"""
_HORIZON_S = 2.5


def face_and_path(yaw: np.ndarray, elevation: np.ndarray, path_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit face normals and head paths (..., 3) of a near-side player (hitting toward +y)."""
    lift = elevation + np.radians(path_deg)
    normal = np.stack([np.sin(yaw) * np.cos(elevation), np.cos(yaw) * np.cos(elevation), np.sin(elevation)], -1)
    path = np.stack([np.sin(yaw) * np.cos(lift), np.cos(yaw) * np.cos(lift), np.sin(lift)], -1)
    return normal, path


def returns(contact: np.ndarray, normal: np.ndarray, head_velocity: np.ndarray, racket: RacketConfig = RacketConfig(),
            params: BallParams = BallParams()):
    """The forecast return (physics.forecast.ShotForecast) of NOMINAL_INCOMING met at `contact`
    (N, 3) by a head moving at `head_velocity` with face `normal` (both (N, 3))."""
    head = racket.contact_head(params)
    incoming = np.tile(NOMINAL_INCOMING, (len(contact), 1))
    vel, spin, _ = sphere_impact(incoming, np.zeros_like(incoming), normal, head_velocity, head.restitution, head.friction, 0.0,
                                 params, head.effective_mass_kg)
    return forecast_shot(contact, vel, spin, ball_flight("hard", 120, params), target_side=1, horizon_s=_HORIZON_S)


def choose_faces(contact: np.ndarray, speed: np.ndarray, path_deg: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per contact (N,), the face normal and head path (N, 3) whose return lands nearest `target`
    (N, 2) in the far court, by a coarse grid and finer ones about its best; and that landing."""
    n = len(contact)
    aim = np.arctan2(target[:, 0] - contact[:, 0], target[:, 1] - contact[:, 1])
    yaw = aim[:, None] + np.linspace(-0.35, 0.35, 9)[None]
    elevation = np.linspace(-0.5, 0.5, 11)
    yaw, elevation = np.repeat(yaw, len(elevation), 1), np.tile(elevation, (n, 9))
    best_yaw, best_elev = aim.copy(), np.zeros(n)
    g = np.arange(-2, 3)
    for level in range(SEARCH_LEVELS):
        if level:
            step_yaw, step_elev = 0.0875 / 2**level, 0.1 / 2**level
            yaw = best_yaw[:, None] + np.repeat(g * step_yaw, len(g))[None]
            elevation = best_elev[:, None] + np.tile(g * step_elev, len(g))[None]
        k = yaw.shape[1]
        normal, path = face_and_path(yaw, elevation, np.repeat(path_deg[:, None], k, 1))
        shot = returns(np.repeat(contact, k, 0), normal.reshape(-1, 3), (speed[:, None, None] * path).reshape(-1, 3))
        miss = np.linalg.norm(shot.bounce_pos[:, :2] - np.repeat(target, k, 0), axis=1)
        low = np.maximum(NET_MARGIN_M - np.nan_to_num(shot.net_clearance, nan=0.0), 0.0)
        cost = np.where(shot.bounced & shot.clears_net, np.nan_to_num(miss, nan=1e3) + 4.0 * low, 1e3).reshape(n, k)
        pick = cost.argmin(1)
        best_yaw, best_elev = yaw[np.arange(n), pick], elevation[np.arange(n), pick]
    normal, path = face_and_path(best_yaw, best_elev, path_deg)
    landing = returns(contact, normal, speed[:, None] * path).bounce_pos[:, :2]
    return normal, path, landing


def steered_dofs() -> np.ndarray:
    """(75,) which entries of a key's (pelvis, hinge angles) vector the steering may change."""
    mask = np.zeros(3 + 3 * NUM_JOINTS, bool)
    mask[0] = True  # pelvis yaw
    for name in STEERED_JOINTS:
        j = JOINT_INDEX[name]
        mask[3 + 3 * j: 6 + 3 * j] = True
    return mask


def head_jacobians(root: np.ndarray, values: np.ndarray, offsets: np.ndarray, racket: RacketPoints) -> tuple[np.ndarray, ...]:
    """Head centre and face normal (N, 3) of key poses (root (N, 3), values (N, 75) = pelvis and
    hinge angles) and their Jacobians (N, 3, 75) with respect to the values."""
    q = torch.as_tensor(values, dtype=torch.float64).requires_grad_(True)
    root_t = torch.as_tensor(root, dtype=torch.float64)
    with torch.enable_grad():
        angles = q[:, 3:].reshape(-1, NUM_JOINTS, 3)
        pos, rot = forward_kinematics(root_t, local_rotations(q[:, :3], angles), torch.as_tensor(offsets, dtype=torch.float64))
        centre = racket_world(pos, rot, torch.as_tensor(racket.head_centre, dtype=torch.float64))
        normal = quat_apply(rot[:, JOINT_INDEX["R_Wrist"]], torch.as_tensor(racket.head_normal, dtype=torch.float64).expand_as(centre))
        rows = [torch.autograd.grad(out[:, c].sum(), q, retain_graph=True)[0] for out in (centre, normal) for c in range(3)]
    jac = torch.stack(rows, 1).numpy()
    return centre.detach().numpy(), normal.detach().numpy(), jac[:, :3], jac[:, 3:]


def steer_tangents(tangent: np.ndarray, jac_normal: np.ndarray, goals: list[tuple[np.ndarray, np.ndarray, float]]) -> np.ndarray:
    """Tangents (N, 75) nearest `tangent` that make up each goal's miss (N, 3) through its Jacobian
    (N, 3, 75), weighted, with the key's face turning slowly through `jac_normal` (least squares
    over steered_dofs(); see the weights above)."""
    mask = steered_dofs()
    a_n = jac_normal[:, :, mask]
    lhs = FACE_TURN_WEIGHT * np.einsum("nik,nil->nkl", a_n, a_n) + STEER_DAMPING * np.eye(int(mask.sum()))
    rhs = FACE_TURN_WEIGHT * np.einsum("nik,ni->nk", a_n, -np.einsum("nij,nj->ni", jac_normal, tangent))
    for jac, miss, weight in goals:
        a = jac[:, :, mask]
        lhs = lhs + weight * np.einsum("nik,nil->nkl", a, a)
        rhs = rhs + weight * np.einsum("nik,ni->nk", a, miss)
    out = tangent.copy()
    out[:, mask] += np.linalg.solve(lhs, rhs[..., None])[..., 0]
    return out


def _step_ends(picks: list) -> tuple[np.ndarray, np.ndarray]:
    """Roots (2N, 3) and (pelvis, hinge angles) values (2N, 75) of the poses that start and end
    the control step about each (builder, key index): the key's root, the swing's interpolation."""
    roots, values = [], []
    for b, i in picks:
        pelvis, angles = b.upper_body(b.keys[i].time + np.array([-0.5, 0.5]) / FPS)
        roots.append(np.repeat(b.keys[i].root[None], 2, 0))
        values.append(np.concatenate([pelvis, angles.reshape(2, -1)], 1))
    return np.concatenate(roots), np.concatenate(values)


def contact_chords(picks: list, offsets: np.ndarray, racket: RacketPoints, touch: np.ndarray) -> tuple[np.ndarray, ...]:
    """For each (builder, key index), over the control step about the key as the environment sweeps
    it: the head's chord velocity (N, 3) and the face normal at fraction `touch` (N,) of the step
    (N, 3, the two end poses' normals blended), and their Jacobians (N, 3, 75) with respect to the
    key's tangent (which moves the step's two end poses by the cubic's Hermite weights)."""
    roots, values = _step_ends(picks)
    weights = []
    for b, i in picks:
        w = b.swing_time(b.keys[i].time + np.array([-0.5, 0.5]) / FPS)
        before, after = b.keys[i].time - b.keys[i - 1].time, b.keys[i + 1].time - b.keys[i].time
        s_in, s_out = (w[0] - b.keys[i - 1].time) / before, (w[1] - b.keys[i].time) / after
        weights.append([(s_in**3 - s_in**2) * before, (s_out**3 - 2 * s_out**2 + s_out) * after])
    centre, normal, jac_c, jac_n = head_jacobians(roots, values, offsets, racket)
    weights = np.array(weights)[:, :, None, None]
    centre, normal = centre.reshape(-1, 2, 3), normal.reshape(-1, 2, 3)
    jac_c, jac_n = (j.reshape(-1, 2, 3, j.shape[-1]) * weights for j in (jac_c, jac_n))
    chord = (centre[:, 1] - centre[:, 0]) * FPS
    blend = np.stack([1.0 - touch, touch], 1)[:, :, None]
    face = (normal * blend).sum(1)
    size = np.linalg.norm(face, axis=1, keepdims=True)
    return chord, (jac_c[:, 1] - jac_c[:, 0]) * FPS, face / size, (jac_n * blend[..., None]).sum(1) / size[..., None]


def aim_swings(builders: list, offsets: np.ndarray, racket: RacketPoints, rng: np.random.Generator) -> None:
    """Aim every groundstroke contact of solved PointBuilders in place (steps 1-3 above)."""
    picks = [(b, i) for b in builders for i, k in enumerate(b.keys) if k.shot is not None and b.plan.shots[k.shot].stroke != "serve"]
    if not picks:
        return

    def state() -> tuple[np.ndarray, ...]:
        per_builder = {id(b): (b.key_values(), b.key_tangents()) for b, _ in picks}
        root = np.stack([b.keys[i].root for b, i in picks])
        values = np.stack([per_builder[id(b)][0][i] for b, i in picks])
        tangents = np.stack([per_builder[id(b)][1][i] for b, i in picks])
        centre, _, jac_c, jac_n = head_jacobians(root, values, offsets, racket)
        return centre, tangents, jac_c, jac_n

    centre, tangents, jac_c, _ = state()
    key_speed = np.linalg.norm(np.einsum("nij,nj->ni", jac_c, tangents), axis=1)
    # The environment sees the head's chord over the control step about the key: the re-timed
    # swing covers this much key time in it (less than SWING_WARP frames' worth: the pace peaks there).
    pace = np.array([np.diff(b.swing_time(b.keys[i].time + np.array([-0.5, 0.5]) / FPS))[0] * FPS for b, i in picks])
    strokes = [b.plan.shots[b.keys[i].shot].stroke for b, i in picks]
    speed = np.minimum(key_speed * pace, [HEAD_SPEED_MAX[stroke] for stroke in strokes])
    path_deg = np.array([PATH_ANGLE_DEG[stroke] for stroke in strokes])
    target = np.stack([rng.uniform(*TARGET_X, len(picks)), rng.uniform(*TARGET_Y, len(picks))], 1)
    normal, path, _ = choose_faces(centre, speed, path_deg, target)
    for (b, i), n in zip(picks, normal):
        b.keys[i].normal = n
    rows = [b.contact_request(b.keys[i], racket, FACE_WEIGHT) for b, i in picks]
    solved = solve_key_poses(KeyBatch(*(np.array(c) for c in zip(*rows))), offsets, racket)
    for (b, i), r, p, a in zip(picks, solved.root, solved.pelvis, solved.angles):
        b.keys[i].root, b.keys[i].pelvis, b.keys[i].angles = r, p, a
    # Steered to the speed the face was chosen for (the second solve changes the keys' pace a little):
    # first the key's own velocity, then the chord the environment sees, which the cubic bends.
    _, tangents, jac_c, jac_n = state()
    steered = steer_tangents(tangents, jac_n, [(jac_c, key_speed[:, None] * path - np.einsum("nij,nj->ni", jac_c, tangents), 1.0)])
    wanted = speed[:, None] * path
    # The ball touches the strings a little before the chord's midpoint, where it meets the head's
    # centre: when the gap of a ball radius and half the head's thickness has closed.
    gap = BallParams().radius_m + 0.5 * RacketConfig().head_thickness_m
    closing = np.einsum("ni,ni->n", wanted - NOMINAL_INCOMING, normal)
    touch = 0.5 - gap * FPS / np.maximum(closing, 1.0)

    def steer_to(normal: np.ndarray, steered: np.ndarray) -> np.ndarray:
        for _ in range(CHORD_ITERATIONS):
            for (b, i), tangent in zip(picks, steered):
                b.steered[i] = tangent
            chord, chord_jac, face, face_jac = contact_chords(picks, offsets, racket, touch)
            # the blended normal is sign-free: compare it with the chosen face on its own side
            chosen = normal * np.sign((face * normal).sum(1, keepdims=True))
            steered = steer_tangents(steered, jac_n, [(chord_jac, wanted - chord, 1.0), (face_jac, chosen - face, TOUCH_FACE_WEIGHT)])
        for (b, i), tangent in zip(picks, steered):
            b.steered[i] = tangent
        return steered

    steered = steer_to(normal, steered)
    # What the model of the face search leaves out (the swept head turning through the touch, where
    # on the strings the ball lands), the environment's own swept test measures: turn the face by
    # the direction error of the return it gives, and steer again.
    head = RacketConfig().contact_head(BallParams())
    intended, _, _ = sphere_impact(np.tile(NOMINAL_INCOMING, (len(picks), 1)), np.zeros((len(picks), 3)), normal, wanted,
                                   head.restitution, head.friction, 0.0, BallParams(), head.effective_mass_kg)
    for _ in range(CALIBRATION_ROUNDS):
        played = swept_returns(picks, offsets, racket)
        yaw_err = np.arctan2(played[:, 0], played[:, 1]) - np.arctan2(intended[:, 0], intended[:, 1])
        elev_err = np.arcsin(played[:, 2] / np.linalg.norm(played, axis=1)) - np.arcsin(intended[:, 2] / np.linalg.norm(intended, axis=1))
        ok = np.isfinite(yaw_err) & np.isfinite(elev_err)
        yaw = np.arctan2(normal[:, 0], normal[:, 1]) - np.where(ok, yaw_err, 0.0)
        elevation = np.arcsin(np.clip(normal[:, 2], -1, 1)) - np.where(ok, elev_err, 0.0)
        normal = face_and_path(yaw, elevation, np.zeros(len(picks)))[0]
        steered = steer_to(normal, steered)


def swept_returns(picks: list, offsets: np.ndarray, racket: RacketPoints) -> np.ndarray:
    """(N, 3) the velocity NOMINAL_INCOMING leaves each aimed contact with, met at the midpoint of
    the head's chord over the control step about the key, as the environment plays it (NaN where
    the swept test finds no touch)."""
    roots, values = _step_ends(picks)
    dt64 = torch.float64
    with torch.no_grad():
        values_t = torch.as_tensor(values, dtype=dt64)
        pos, rot = forward_kinematics(torch.as_tensor(roots, dtype=dt64),
                                      local_rotations(values_t[:, :3], values_t[:, 3:].reshape(-1, NUM_JOINTS, 3)),
                                      torch.as_tensor(offsets, dtype=dt64))
        centre, quat = _racket_pose(pos, rot, JOINT_INDEX["R_Wrist"], racket.head_centre, racket.head_rotation)
    centre, quat = centre.reshape(-1, 2, 3), quat.reshape(-1, 2, 4)
    hit = meet_midstep(centre[:, 0], quat[:, 0], centre[:, 1], quat[:, 1], np.tile(NOMINAL_INCOMING, (len(picks), 1)), 1.0 / FPS)
    return np.where(hit.hit[:, None], hit.vel, np.nan)


def meet_midstep(c0: np.ndarray, q0: np.ndarray, c1: np.ndarray, q1: np.ndarray, incoming: np.ndarray, dt: float,
                 racket: RacketConfig = RacketConfig(), params: BallParams = BallParams()):
    """A ball flying straight at `incoming` (N, 3) that reaches the midpoint of the head's chord
    halfway through a step of `dt`, against the head swept from pose (c0, q0) to (c1, q1) (centres
    (N, 3), wxyz quaternions (N, 4)) as the tennis environment sweeps it: the RacketHit."""
    meet = 0.5 * (c0 + c1)
    start, end = meet - 0.5 * dt * incoming, meet + 0.5 * dt * incoming
    return swept_racket_hit(start, incoming, end, incoming, np.zeros_like(incoming), c0, q0, c1, q1, dt, racket.contact_head(params), params)


def racket_track(clip, grip: str, racket: RacketConfig = RacketConfig()) -> tuple[np.ndarray, np.ndarray]:
    """(T, 3) head centres and (T, 4) racket frames (wxyz; z the face normal) of a MotionClip."""
    frame = racket_frame_in_wrist(racket, clip.handedness, grip, clip.shape)
    with torch.no_grad():
        pos, rot = forward_kinematics(torch.as_tensor(clip.root_pos), torch.as_tensor(clip.rotations), joint_offsets(clip.shape))
        return _racket_pose(pos, rot, dominant_wrist(clip.handedness), frame.head_centre, frame.rotation)


def _racket_pose(pos: torch.Tensor, rot: torch.Tensor, wrist: int, centre_in_wrist: np.ndarray, rotation_in_wrist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Head centres (N, 3) and racket frames (N, 4, wxyz) from forward kinematics (N, 24, 3/4)."""
    w = rot[:, wrist]
    centre = pos[:, wrist] + quat_apply(w, torch.as_tensor(centre_in_wrist, dtype=w.dtype).expand(len(w), 3))
    quat = quat_multiply(w, matrix_to_quat(torch.as_tensor(rotation_in_wrist, dtype=w.dtype)).expand(len(w), 4))
    return centre.numpy(), quat.numpy()


def with_met_contacts(clip, grip: str):
    """The clip with each aimed contact's position where the environment meets the ball: the
    midpoint of the head's chord over the step that ends on the contact frame (the key pose put
    the head on the planned point halfway through that step, but the swing bends about it)."""
    centre, _ = racket_track(clip, grip)
    contacts = [
        dataclasses.replace(c, position=tuple(float(v) for v in 0.5 * (centre[c.frame - 1] + centre[c.frame])))
        if c.own and c.stroke != "serve" and 1 <= c.frame < len(centre) else c
        for c in clip.contacts
    ]
    return dataclasses.replace(clip, contacts=contacts)
