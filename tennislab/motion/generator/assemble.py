"""From a planned point to a MotionClip: key poses, footwork, pelvis path, legs, contacts.

`build_point` turns a PointPlan into key-pose requests (for the batched solver) and, once they
are solved, `finish_point` lays out the feet and pelvis and interpolates the upper body, giving
per-frame pelvis, hinge angles and the frames where the free hand should hold the racket.
"""

from __future__ import annotations

import dataclasses
from typing import Literal, Optional

import numpy as np

from tennislab.humanoid.skeleton import JOINT_INDEX, NUM_JOINTS, ankle_height, rest_positions
from tennislab.motion.generator import footwork
from tennislab.motion.generator.footwork import Plant
from tennislab.motion.generator.plan import (
    FPS,
    MIN_RECOVERY_S,
    SERVE_STANCE,
    SPLIT_LANDING_S,
    PointPlan,
    approach_window,
    recovery_start,
    recovery_target,
    recovery_window,
    rest_position,
)
from tennislab.motion.generator.poses import TEMPLATES, RacketPoints, template_angles
from tennislab.motion.generator.styles import Style

Swings = Literal["keyed", "aimed"]
"""keyed: the swing passes contact as the key poses' cubic gives; aimed: the face and the head's
path at contact are chosen to return a typical ball deep into the far court (generator.aim)"""

SWING_WARP = 3.0
"""how much faster than its average pace a swing passes through contact (at most 3: monotone)"""
SWING_GAIN = 3.0
"""tangent at a passing key (contact) as a multiple of the slower neighbouring secant; 3 is the
most a cubic segment starting from rest takes without overshooting"""


@dataclasses.dataclass
class Key:
    """One upper-body key pose of a point, before and after solving."""

    time: float
    template: str
    hold: bool
    """zero velocity here (a turning point of the swing); else the swing passes through"""
    root: np.ndarray
    contact: Optional[np.ndarray] = None
    normal: Optional[np.ndarray] = None
    root_free: bool = False
    pelvis: Optional[np.ndarray] = None
    angles: Optional[np.ndarray] = None
    shot: Optional[int] = None
    """index of the shot whose contact this key is"""


def _face_normal(stroke: str, rng: np.random.Generator) -> np.ndarray:
    """Wanted racket-face normal at contact: toward the far court, closed for topspin, open for slices."""
    aim = rng.uniform(-0.25, 0.25)
    tilt = {"forehand": -0.12, "backhand": -0.1, "slice": 0.4, "serve": -0.05}[stroke] + rng.uniform(-0.08, 0.08)
    n = np.array([np.sin(aim), np.cos(aim), tilt])
    return n / np.linalg.norm(n)


class PointBuilder:
    """Keys, feet and pelvis of one point for one style (right-handed frame)."""

    def __init__(self, style: Style, plan: PointPlan, rng: np.random.Generator, offsets: np.ndarray, swings: Swings = "keyed"):
        self.style = style
        self.plan = plan
        self.rng = rng
        self.offsets = offsets
        self.swings = swings
        self.steered: dict[int, np.ndarray] = {}
        """key index -> its (pelvis, hinge angles) tangent, where generator.aim steered it"""
        rest = rest_positions(style.shape)
        self.scale = style.shape.height_m / 1.85
        self.rest_z = float(rest[0, 2])
        self.ready_z = self.rest_z - 0.09 * self.scale
        self.ankle_z = ankle_height(style.shape)
        # Highest pelvis over a stance ~0.8 m wide with the knees still bent (legs at 92% of reach).
        hip_drop = -offsets[JOINT_INDEX["R_Hip"], 2]
        legs = 0.92 * footwork.leg_length(offsets, "R")
        self.stance_z_max = self.ankle_z + hip_drop + float(np.sqrt(legs**2 - (0.4 * self.scale) ** 2))
        self.keys: list[Key] = []
        self._make_keys()

    # ---- keys -------------------------------------------------------------------------------
    def _template(self, stroke: str, phase: str) -> str:
        if stroke == "backhand":
            return f"backhand{1 if self.style.backhand == 'one' else 2}_{phase}"
        return f"{stroke}_{phase}"

    def _make_keys(self) -> None:
        plan, rng = self.plan, self.rng
        start_root = np.array([plan.recovery_xy[0], plan.recovery_xy[1], self.ready_z])
        first = plan.shots[0]
        self.keys.append(Key(0.0, "serve_stance" if first.stroke == "serve" else "ready", True, start_root))
        for i, shot in enumerate(plan.shots):
            tc = shot.contact_frame / FPS
            tau = shot.tempo
            root = np.array([shot.root_guess[0], shot.root_guess[1], self.stance_z_max - 0.03 * self.scale])
            if shot.stroke == "serve":
                root[2] = self.rest_z + 0.05
                timeline = [(-1.35, "stance", True), (-0.5, "trophy", True), (-0.14, "drop", False)]
                after = [(0.4, "follow", True)]
            else:
                t_ready = shot.prev_opponent_frame / FPS + SPLIT_LANDING_S
                self.keys.append(Key(t_ready, "ready", True, root))
                timeline = [(-0.22 * tau, "back", True)]
                after = [(0.38 * tau, "follow", True)]
            for dt, phase, hold in timeline:
                self.keys.append(Key(tc + dt, self._template(shot.stroke, phase), hold, root))
            # An aimed contact sits halfway through the control step that ends on its frame (aim.py).
            t_key = tc - 0.5 / FPS if self.swings == "aimed" and shot.stroke != "serve" else tc
            self.keys.append(
                Key(t_key, self._template(shot.stroke, "contact"), False, root, contact=shot.contact,
                    normal=_face_normal(shot.stroke, rng), root_free=True, shot=i)
            )
            for dt, phase, hold in after:
                self.keys.append(Key(tc + dt, self._template(shot.stroke, phase), hold, root))
        last = self.keys[-1].time
        self.keys.append(Key(last + 0.6, "ready", True, start_root))
        self.keys.sort(key=lambda k: k.time)
        for key in self.keys:
            key.pelvis, key.angles = self._jittered_template(key.template)

    def _jittered_template(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Template angles with a few degrees of noise on every hinge the template bends."""
        pelvis, angles = template_angles(name)
        angles = angles + np.radians(4.0) * self.rng.standard_normal(angles.shape) * (np.abs(angles) > 0)
        return pelvis + np.radians([6.0, 3.0, 2.0]) * self.rng.standard_normal(3), angles

    def contact_requests(self, racket: RacketPoints) -> list[tuple]:
        """KeyBatch rows (see poses.KeyBatch field order) for this point's contact keys."""
        return [self.contact_request(key, racket) for key in self.keys if key.shot is not None]

    def contact_request(self, key: Key, racket: RacketPoints, normal_weight: float = 1.0) -> tuple:
        """The KeyBatch row of one contact key, as it stands now."""
        free = TEMPLATES[key.template].free_hand
        z_max = self.rest_z + 0.2 * self.scale if key.template == "serve_contact" else self.stance_z_max
        return (
            key.root, key.pelvis, key.angles, key.contact, 1.0, key.normal, normal_weight,
            racket.upper_grip if free == "handle" else racket.throat, float(free is not None), True, z_max,
            self.stance_z_max - 0.12 * self.scale,
        )

    def accept(self, roots: np.ndarray, pelvis: np.ndarray, angles: np.ndarray) -> None:
        """Take the solved contact keys (in contact_requests order)."""
        for key, r, p, a in zip((k for k in self.keys if k.shot is not None), roots, pelvis, angles):
            key.root, key.pelvis, key.angles = r, p, a

    # ---- motion -----------------------------------------------------------------------------
    def key_values(self) -> np.ndarray:
        """(K, 75) each key's pelvis (yaw, lean, roll) and hinge angles, flattened."""
        return np.stack([np.concatenate([k.pelvis, k.angles.reshape(-1)]) for k in self.keys])

    def key_tangents(self) -> np.ndarray:
        """(K, 75) the cubic's velocity at each key, per second of key time (before the swing's
        re-timing multiplies it by SWING_WARP at contact): the steered ones where aim.py set them."""
        times = np.array([k.time for k in self.keys])
        values = self.key_values()
        hold = np.array([k.hold for k in self.keys])
        tangents = np.zeros_like(values)
        inner = np.arange(1, len(times) - 1)
        # Fritsch-Carlson-like: as fast as possible through a passing key without overshooting it.
        before = (values[inner] - values[inner - 1]) / (times[inner] - times[inner - 1])[:, None]
        after = (values[inner + 1] - values[inner]) / (times[inner + 1] - times[inner])[:, None]
        fastest = np.where(before * after > 0, np.sign(before) * np.minimum(np.abs(before), np.abs(after)) * SWING_GAIN, 0.0)
        tangents[inner] = np.where(hold[inner, None], 0.0, fastest)
        for i, tangent in self.steered.items():
            tangents[i] = tangent
        return tangents

    def upper_body(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pelvis (T, 3) and hinge angles (T, 24, 3) by cubic Hermite between the keys."""
        times = np.array([k.time for k in self.keys])
        values = self.key_values()
        hold = np.array([k.hold for k in self.keys])
        tangents = self.key_tangents()
        t = self.swing_time(t)
        idx = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
        h = (times[idx + 1] - times[idx])[:, None]
        s = np.clip((t[:, None] - times[idx, None]) / h, 0.0, 1.0)
        h00, h10, h01, h11 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2
        out = h00 * values[idx] + h10 * h * tangents[idx] + h01 * values[idx + 1] + h11 * h * tangents[idx + 1]
        return out[:, :3], out[:, 3:].reshape(len(t), NUM_JOINTS, 3)

    def swing_time(self, t: np.ndarray) -> np.ndarray:
        """Re-time each swing (from the hold key before a contact to the hold key after it) so it
        accelerates into contact and decelerates out of it, SWING_WARP times faster at contact
        (monotone for SWING_WARP <= 3).

        Only the timing changes, not the path through the keys, and contact stays on its frame."""
        times = np.array([k.time for k in self.keys])
        hold = np.array([k.hold for k in self.keys])
        warped = np.array(t, dtype=float)
        g = SWING_WARP
        for i, key in enumerate(self.keys):
            if key.shot is None:
                continue
            b = max(j for j in range(i) if hold[j]) if any(hold[:i]) else 0
            f = min((j for j in range(i + 1, len(times)) if hold[j]), default=len(times) - 1)
            tb, tc, tf = times[b], times[i], times[f]
            into = (t > tb) & (t <= tc)
            u = (t[into] - tb) / (tc - tb)
            # cubic with slope 1 (the keys' own pace) at the swing's start and g at contact
            warped[into] = tb + (tc - tb) * ((g - 1) * u**3 + (1 - g) * u**2 + u)
            out = (t > tc) & (t < tf)
            u = (t[out] - tc) / (tf - tc)
            warped[out] = tc + (tf - tc) * ((g - 2) * u**3 + (3 - 2 * g) * u**2 + g * u)
        return warped

    def free_hand_schedule(self, t: np.ndarray, racket: RacketPoints) -> tuple[np.ndarray, np.ndarray]:
        """Frames where the free hand holds the racket (between two keys that both hold it) and
        the racket point it holds there (sliding from throat to handle between such keys)."""
        times = np.array([k.time for k in self.keys])
        points = {"throat": racket.throat, "handle": racket.upper_grip}
        spec = [TEMPLATES[k.template].free_hand for k in self.keys]
        idx = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
        both = np.array([spec[i] is not None and spec[i + 1] is not None for i in range(len(times) - 1)])
        held = both[idx] | ((t <= times[0]) & (spec[0] is not None))
        a = np.stack([points.get(spec[i], racket.throat) for i in idx])
        b = np.stack([points.get(spec[i + 1], racket.throat) for i in idx])
        s = np.clip((t - times[idx]) / (times[idx + 1] - times[idx]), 0.0, 1.0)[:, None]
        return held, a + (b - a) * s

    # ---- feet and pelvis --------------------------------------------------------------------
    def _stance(self, stroke: str, centre: np.ndarray) -> list[tuple[np.ndarray, float]]:
        """Feet (xy, toe heading) around the pelvis position `centre` (xy) for a stroke."""
        rng, s = self.rng, self.scale
        w = rng.uniform(0.36, 0.48) * s
        if stroke == "forehand" and rng.random() < 0.8:  # open stance (~80% of pro forehands)
            left, right = (centre + [-w, -0.02 * s], 0.35), (centre + [w, -0.12 * s], -0.25)
        elif stroke == "forehand":  # neutral: the free-side foot steps toward the net
            left, right = (centre + [-0.12 * s, 0.3 * s], -0.5), (centre + [0.22 * s, -0.28 * s], -1.3)
        elif stroke == "backhand" and self.style.backhand == "two" and rng.random() < 0.35:  # open 2H
            left, right = (centre + [-w, -0.12 * s], 0.45), (centre + [w, -0.02 * s], -0.3)
        else:  # neutral / closed backhand: the racket-side foot steps across
            left, right = (centre + [0.22 * s, -0.3 * s], 1.2), (centre + [-0.12 * s, 0.32 * s], 0.6)
        return [(np.asarray(left[0], float), left[1]), (np.asarray(right[0], float), right[1])]

    def _within_reach(self, feet: list[tuple[np.ndarray, float]], root: np.ndarray) -> list[tuple[np.ndarray, float]]:
        """Pull stance feet toward the pelvis until both legs reach them from pelvis height root[2],
        with room for the pelvis to turn and lean."""
        hip_drop = -self.offsets[JOINT_INDEX["R_Hip"], 2]
        legs = footwork.LEG_REACH * 0.95 * footwork.leg_length(self.offsets, "R")
        height = root[2] - hip_drop - self.ankle_z
        allowed = max(np.sqrt(max(legs**2 - height**2, 0.0)) - 0.08, 0.08)
        out = []
        for xy, yaw in feet:
            d = xy - root[:2]
            dist = np.linalg.norm(d)
            out.append((root[:2] + d * min(1.0, allowed / max(dist, 1e-9)), yaw))
        return out

    def _ready_feet(self, centre: np.ndarray, width: float) -> list[tuple[np.ndarray, float]]:
        return [(centre + [-width, -0.03], 0.18), (centre + [width, -0.03], -0.18)]

    def _waits(self, hits: list[np.ndarray]) -> tuple[list[Optional[np.ndarray]], np.ndarray]:
        """Per shot, where the pelvis waits for it at its split step (None for a serve), and where
        it recovers to after the last shot. Each wait is the point nearest the recovery position
        that the pelvis reaches from its previous hitting position (or serve landing) in time and
        leaves in time to reach the next one: the solved hitting positions differ from the plan's
        guesses by ~0.2 m, which the plan's own limits cannot foresee."""
        plan, s = self.plan, self.scale
        waits: list[Optional[np.ndarray]] = []
        leave: Optional[tuple[float, np.ndarray]] = None
        for shot, hit in zip(plan.shots, hits):
            if shot.stroke == "serve":
                waits.append(None)
            else:
                reach_hit = (hit, approach_window(shot.contact_frame, shot.setup_lead, shot.prev_opponent_frame))
                if leave is None:
                    waits.append(rest_position(plan.recovery_xy, [reach_hit]))
                else:
                    window = recovery_window(leave[0], shot.prev_opponent_frame, plan.num_frames)
                    waits.append(rest_position(plan.recovery_xy, [(leave[1], window), reach_hit]) if window > MIN_RECOVERY_S else leave[1].copy())
            leave = recovery_start(shot, hit, s)
        assert leave is not None
        return waits, recovery_target(leave[1], plan.recovery_xy, recovery_window(leave[0], None, plan.num_frames))

    def lower_body_plan(self) -> tuple[list[Plant], tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
        """Footsteps, pelvis xy keys (times, (K, 2)) and pelvis height keys (times, (K,))."""
        plan, rng, s = self.plan, self.rng, self.scale
        contact_keys = {k.shot: k for k in self.keys if k.shot is not None}
        plants: list[dict] = []
        current = [-1, -1]

        def put(foot: int, lift: float, land: float, xy: np.ndarray, yaw: float) -> None:
            if current[foot] >= 0:
                prev = plants[current[foot]]
                lift = max(lift, prev["land"] + 0.05)
                land = max(land, lift + 0.08)
                prev["lift"] = lift
            plants.append({"foot": foot, "land": land, "lift": np.inf, "xy": np.asarray(xy, float), "yaw": yaw})
            current[foot] = len(plants) - 1

        def feet_now() -> list[tuple[np.ndarray, float]]:
            return [(plants[current[f]]["xy"], plants[current[f]]["yaw"]) for f in (0, 1)]

        def walk(target: list[tuple[np.ndarray, float]], t0: float, t1: float, first: int, stride: float) -> None:
            """Alternating steps from the current feet to `target` between t0 and t1 (last landing)."""
            start = feet_now()
            dist = max(np.linalg.norm(target[f][0] - start[f][0]) for f in (0, 1))
            if dist < 0.04:
                return
            # Enough steps for the distance, and a step at least every ~0.4 s so that no foot stays
            # behind while the pelvis travels; at most one every 0.1 s.
            n = max(2, int(np.ceil(dist / stride)), int(round((t1 - t0) / 0.4)))
            n = min(n, max(2, int((t1 - t0) / 0.1)))
            h = (t1 - t0) / (n + 0.5)
            swing = float(np.clip(1.4 * h, 0.12, 0.34))
            h = (t1 - t0 - swing) / max(n - 1, 1)
            feet = [first if i % 2 == 0 else 1 - first for i in range(n)]
            counts = [feet.count(0), feet.count(1)]
            done = [0, 0]
            travel = target[0][0] + target[1][0] - start[0][0] - start[1][0]
            heading = np.arctan2(-travel[0], travel[1]) if np.linalg.norm(travel) > 0.1 else 0.0
            run = dist > 1.6
            for i, foot in enumerate(feet):
                done[foot] += 1
                lift = t0 + i * h
                # Plant where the pelvis (a min-jerk path from t0 to t1) will be mid-stance.
                mid_stance = 0.5 * (lift + swing + (t0 + (i + 2) * h if i + 2 < n else t1))
                u = float(np.clip((mid_stance - t0) / (t1 - t0), 0.0, 1.0))
                u = 1.0 if done[foot] == counts[foot] else u**3 * (10 - 15 * u + 6 * u**2)
                xy = start[foot][0] + u * (target[foot][0] - start[foot][0])
                yaw = target[foot][1] if u >= 1 else (0.6 * heading if run else start[foot][1])
                put(foot, lift, lift + swing, xy, yaw)

        xy_keys: list[tuple[float, np.ndarray]] = []
        z_keys: list[tuple[float, float]] = []
        first = plan.shots[0]
        waits, final_wait = self._waits([contact_keys[i].root[:2] for i in range(len(plan.shots))])
        if first.stroke == "serve":
            key = contact_keys[0]
            stance_centre = key.root[:2] + SERVE_STANCE * s
            feet0 = [(stance_centre + [0.1 * s, 0.28 * s], -0.8), (stance_centre + [-0.06 * s, -0.3 * s], -1.45)]
            start_xy = stance_centre
        else:
            start_xy = waits[0]
            feet0 = self._ready_feet(start_xy, 0.33 * s)
        for f in (0, 1):
            put(f, -1.0, -1.0, *feet0[f])
        xy_keys.append((0.0, start_xy))
        z_keys.append((0.0, self.ready_z + (0.04 if first.stroke == "serve" else 0.0)))
        here = start_xy
        for i, shot in enumerate(plan.shots):
            key = contact_keys[i]
            tc = shot.contact_frame / FPS
            hit = key.root[:2]
            if shot.stroke == "serve":
                stance_centre = xy_keys[0][1]
                xy_keys += [(tc - 0.5, stance_centre), (tc, hit)]
                z_keys += [(tc - 1.35, self.ready_z + 0.04), (tc - 0.5, self.rest_z - 0.17 * s), (tc, float(key.root[2]))]
                # The serve's jump: both feet leave before contact; the front foot lands in the court first.
                put(0, tc - 0.22, tc + 0.22, stance_centre + [0.25 * s, 0.75 * s], -0.35)
                put(1, tc - 0.2, tc + 0.45, stance_centre + [0.6 * s, 0.85 * s], -0.7)
                after_hit, here = recovery_start(shot, hit, s)  # the landing
                xy_keys.append((after_hit, here))
                z_keys.append((tc + 0.3, self.ready_z - 0.06 * s))
            else:
                t_split = shot.prev_opponent_frame / FPS + SPLIT_LANDING_S
                width = rng.uniform(0.34, 0.42) * s
                split_feet = self._ready_feet(here, width)
                for f in (0, 1):
                    put(f, t_split - 0.2, t_split - 0.005 * f, *split_feet[f])
                xy_keys.append((t_split, here))
                z_keys += [(t_split - 0.1, self.ready_z + 0.05 * s), (t_split + 0.07, self.ready_z - 0.06 * s)]
                t_setup = tc - shot.setup_lead
                stance = self._within_reach(self._stance(shot.stroke, hit), key.root)
                moving_right = hit[0] > here[0]
                first_foot = 1 if moving_right else 0
                steps_needed = max(np.linalg.norm(stance[f][0] - split_feet[f][0]) for f in (0, 1))
                stride = rng.uniform(0.55, 0.75) * s if steps_needed < 1.6 else rng.uniform(0.8, 1.0) * s
                # the racket-side (right) foot plants last in both stances; choose the first foot to match
                n_guess = max(2, int(np.ceil(steps_needed / stride)))
                if (n_guess % 2 == 1) != (first_foot == 1):
                    first_foot = 1 - first_foot
                walk(stance, t_split + 0.04, t_setup, first_foot, stride)
                after_hit, here = recovery_start(shot, hit, s)  # the hold after contact ends here
                xy_keys += [(t_setup, hit), (after_hit, hit)]
                z_keys += [(t_setup, float(key.root[2])), (after_hit, float(key.root[2]))]
            # recovery to where the next shot is waited for, finished before its split step's hop
            nxt = plan.shots[i + 1] if i + 1 < len(plan.shots) else None
            window = recovery_window(after_hit, nxt.prev_opponent_frame if nxt else None, plan.num_frames)
            t_end = after_hit + window
            if window > MIN_RECOVERY_S:
                target = waits[i + 1] if nxt else final_wait
                ready = self._ready_feet(target, 0.33 * s)
                walk(ready, after_hit + 0.05, t_end, 1 if target[0] > here[0] else 0, rng.uniform(0.55, 0.7) * s)
                xy_keys.append((t_end, target))
                z_keys.append((t_end, self.ready_z))
                here = target
        xy_keys.append((plan.num_frames / FPS + 1.0, here))
        z_keys.append((plan.num_frames / FPS + 1.0, self.ready_z))
        out = [Plant(p["foot"], p["land"], p["lift"], tuple(p["xy"]), p["yaw"]) for p in plants]
        xt = np.array([k[0] for k in xy_keys])
        zt = np.array([k[0] for k in z_keys])
        return out, (xt, np.stack([k[1] for k in xy_keys])), (zt, np.array([k[1] for k in z_keys]))

