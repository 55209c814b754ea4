"""The simulated tennis player as a MuJoCo model, generated in code with MuJoCo's spec API.

24 bodies in SMPL's tree (tennislab.humanoid.skeleton), a free root and 23 x 3 hinges (x, y, z in
that order, so R_local = Rx Ry Rz), PD control through position actuators with the damping on the
joints (facts.md: actuator-side damping blew up at 120 Hz), a racket rigidly held by the dominant
Wrist body and, optionally, 6 residual root force/torque actuators.

Body frames sit on the skeleton's joint frames (body pos = skeleton offset, no body rotation), so
tennislab.kinematics.fk.forward_kinematics equals MuJoCo's xpos/xquat of the 24 bodies.

Collision: body geoms have contype 1 / conaffinity 0, so they touch the ground (and any geom with
conaffinity 1) but never each other or another player (self-collision off). Racket geoms collide
with nothing: its ball impact is a swept test in the simulation loop (the racket_head site).

Policy-side, not modelled here: PD targets are the reference angles plus the action, clamped to the
current angle +- pi/2 (facts.md); residual actions are given in the heading frame and must be turned
into the actuators' frames (force: world frame; torque: the pelvis's local frame).
"""

from __future__ import annotations

import dataclasses
from typing import Optional

import mujoco
import numpy as np

from tennislab.errors import UserError
from tennislab.humanoid.racket import Grip, RacketConfig, dominant_wrist, racket_frame_in_wrist
from tennislab.humanoid.segments import BODY_CONAFFINITY, BODY_CONTYPE, Primitive, body_primitives
from tennislab.humanoid.skeleton import JOINT_NAMES, NUM_JOINTS, PARENTS, BodyShape, joint_offsets, rest_positions
from tennislab.motion.clip import Backhand, Handedness

# Element names (each prefixed by build_spec's `prefix`): bodies are JOINT_NAMES, hinges and their
# PD actuators f"{joint}_{axis}", residual actuators RESIDUAL_NAMES.
ROOT_JOINT = "root"
RACKET_BODY = "racket"
RACKET_HEAD = "racket_head"
"""the head's geom and its site (origin the head centre, x the shaft, z the face normal)"""
RACKET_SECOND_GRIP = "racket_second_grip"
HINGE_AXES = ("x", "y", "z")
NUM_HINGES = 3 * (NUM_JOINTS - 1)
RESIDUAL_NAMES = ("residual_fx", "residual_fy", "residual_fz", "residual_tx", "residual_ty", "residual_tz")

# facts.md: kp/kd per joint group (original system).
_GAINS = {
    "Hip": (500.0, 50.0), "Knee": (500.0, 50.0), "Ankle": (400.0, 40.0), "Toe": (200.0, 20.0),
    "Torso": (1000.0, 100.0), "Spine": (1000.0, 100.0), "Chest": (1000.0, 100.0),
    "Neck": (100.0, 10.0), "Head": (100.0, 10.0), "Thorax": (400.0, 40.0), "Shoulder": (400.0, 40.0),
    "Elbow": (300.0, 30.0), "Wrist": (100.0, 10.0), "Hand": (100.0, 10.0),
}
# name -> sensor on the racket_head site; each gives 3 values in the world frame.
RACKET_SENSORS = {
    "pos": mujoco.mjtSensor.mjSENS_FRAMEPOS,
    "normal": mujoco.mjtSensor.mjSENS_FRAMEZAXIS,
    "axis": mujoco.mjtSensor.mjSENS_FRAMEXAXIS,
    "linvel": mujoco.mjtSensor.mjSENS_FRAMELINVEL,
    "angvel": mujoco.mjtSensor.mjSENS_FRAMEANGVEL,
}
Limits3 = tuple[tuple[float, float], tuple[float, float], tuple[float, float]]
_FULL_TURN = (-180.0, 180.0)


@dataclasses.dataclass(frozen=True)
class HumanoidConfig:
    """One player's body, racket and control options."""

    shape: BodyShape = dataclasses.field(default_factory=BodyShape)
    handedness: Handedness = "right"
    backhand: Backhand = "two"
    """a two-handed player's model gets a racket_second_grip site for the other hand"""
    grip: Grip = "eastern"
    racket: RacketConfig = dataclasses.field(default_factory=RacketConfig)
    residual_root_force: bool = True
    residual_force_scale: float = 31.85
    """gear of the residual actuators: force (N) / torque (N m) per unit of control"""
    wrist_limits_smpl_deg: Limits3 = ((-90.0, 10.0), (-45.0, 45.0), (-90.0, 90.0))
    """dominant wrist hinge ranges of a right-hander about SMPL's x (left), y (up), z (forward)"""
    elbow_limits_smpl_deg: Limits3 = ((-180.0, 90.0), _FULL_TURN, _FULL_TURN)
    """dominant elbow ranges, same frame; a full turn means unlimited"""
    racket_sensors: bool = True
    """head centre, normal, shaft axis, linear and angular velocity as sensors (RACKET_SENSORS)"""
    torque_limit_rad: Optional[float] = None
    """clamp each PD torque to kp times this angle (a tracking error beyond it adds no torque);
    None: unlimited, as in facts.md"""
    armature: float = 0.02
    gain_scale: float = 1.0
    """multiplies every kp and kd of facts.md"""
    timestep: float = 1.0 / 120.0


def hinge_names() -> list[str]:
    """The 69 hinge (and PD actuator) names, unprefixed, in skeleton order: joint 1 x, y, z, joint 2 x, ..."""
    return [f"{n}_{a}" for n in JOINT_NAMES[1:] for a in HINGE_AXES]


def _group(name: str) -> str:
    return name.split("_", 1)[-1] if "_" in name else name


def pd_gains(cfg: HumanoidConfig = HumanoidConfig()) -> tuple[np.ndarray, np.ndarray]:
    """(kp, kd), each (69,), of the hinges in skeleton order (joint 1 x, y, z, joint 2 x, ...)."""
    gains = np.array([_GAINS[_group(n)] for n in JOINT_NAMES[1:]]) * cfg.gain_scale
    return np.repeat(gains[:, 0], 3), np.repeat(gains[:, 1], 3)


def smpl_limits_to_ours(limits_smpl_deg: Limits3) -> np.ndarray:
    """(3, 2) degrees about our (x right, y forward, z up) axes from SMPL's (x left, y up, z forward).

    SMPL -> ours maps x to -x, y to z and z to y (a proper rotation), so a turn of t about SMPL x
    is a turn of -t about our x.
    """
    sx, sy, sz = (np.asarray(r, dtype=np.float64) for r in limits_smpl_deg)
    return np.stack([-sx[::-1], sz, sy])


def mirror_limits(limits_deg: np.ndarray) -> np.ndarray:
    """Ranges of the mirror-image joint: mirroring x -> -x keeps x turns and negates y and z turns."""
    out = limits_deg.copy()
    out[1:] = -limits_deg[1:, ::-1]
    return out


def hinge_limits_deg(cfg: HumanoidConfig) -> tuple[np.ndarray, np.ndarray]:
    """(limited (23, 3) bool, range (23, 3, 2) degrees) per joint 1..23 and hinge x, y, z."""
    ranges = np.tile(np.array(_FULL_TURN), (NUM_JOINTS - 1, 3, 1))
    side = "R_" if cfg.handedness == "right" else "L_"
    for part, smpl in (("Wrist", cfg.wrist_limits_smpl_deg), ("Elbow", cfg.elbow_limits_smpl_deg)):
        ours = smpl_limits_to_ours(smpl)
        if cfg.handedness == "left":
            ours = mirror_limits(ours)
        ranges[JOINT_NAMES.index(side + part) - 1] = ours
    if (ranges[..., 0] > ranges[..., 1]).any():
        raise UserError("joint limits must have lower <= upper")
    limited = (ranges[..., 0] > -180.0) | (ranges[..., 1] < 180.0)
    return limited, ranges


def validate_shape(s: BodyShape) -> None:
    """UserError for a body the builder cannot make (checked before any work that would use it)."""
    if not (1.0 <= s.height_m <= 2.5 and 30.0 <= s.mass_kg <= 200.0):
        raise UserError(f"body height {s.height_m} m / mass {s.mass_kg} kg out of the supported 1-2.5 m, 30-200 kg")
    if min(s.leg_scale, s.arm_scale, s.torso_scale, s.shoulder_width_scale, s.hip_width_scale, s.girth_scale) <= 0.3:
        raise UserError(f"body proportions must be > 0.3: {s}")


def _validate(cfg: HumanoidConfig) -> None:
    if cfg.handedness not in ("right", "left"):
        raise UserError(f"handedness must be 'right' or 'left', got {cfg.handedness!r}")
    if cfg.backhand not in ("one", "two"):
        raise UserError(f"backhand must be 'one' or 'two', got {cfg.backhand!r}")
    validate_shape(cfg.shape)
    if not (0.0 < cfg.timestep <= 0.02 and cfg.armature >= 0 and cfg.gain_scale > 0):
        raise UserError("timestep must be in (0, 0.02] s, armature >= 0 and gain_scale > 0")


_GEOM_TYPES = {"capsule": mujoco.mjtGeom.mjGEOM_CAPSULE, "box": mujoco.mjtGeom.mjGEOM_BOX, "sphere": mujoco.mjtGeom.mjGEOM_SPHERE}


def _add_primitive_geom(body: mujoco.MjsBody, name: str, prim: Primitive, density: float) -> None:
    if prim.kind == "capsule":
        placement = {"fromto": list(prim.start) + list(prim.end), "size": [prim.size[0], 0, 0]}
    else:
        placement = {"pos": list(prim.start), "size": list(prim.size) + [0.0] * (3 - len(prim.size))}
    body.add_geom(name=name, type=_GEOM_TYPES[prim.kind], density=density, contype=BODY_CONTYPE, conaffinity=BODY_CONAFFINITY, **placement)


def _add_racket(wrist: mujoco.MjsBody, cfg: HumanoidConfig, prefix: str) -> None:
    rk = cfg.racket
    frame = racket_frame_in_wrist(rk, cfg.handedness, cfg.grip, cfg.shape)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, frame.rotation.reshape(-1))
    body = wrist.add_body(name=prefix + RACKET_BODY, pos=frame.grip, quat=quat)
    head_mass = rk.head_mass_fraction() * rk.mass_kg
    butt = -rk.grip_from_butt_m
    body.add_geom(name=prefix + "racket_handle", type=mujoco.mjtGeom.mjGEOM_CYLINDER, fromto=[butt, 0, 0, butt + rk.handle_length_m, 0, 0], size=[rk.handle_radius_m, 0, 0], mass=rk.mass_kg - head_mass, contype=0, conaffinity=0, rgba=[0.15, 0.15, 0.15, 1])
    head = frame.head_centre_in_racket()
    # A cylinder's axis is its local z: the racket frame's z is the face normal.
    body.add_geom(name=prefix + RACKET_HEAD, type=mujoco.mjtGeom.mjGEOM_CYLINDER, pos=head, size=[rk.head_radius_m, 0.5 * rk.head_thickness_m, 0], mass=head_mass, contype=0, conaffinity=0, rgba=[0.85, 0.2, 0.1, 0.6])
    body.add_site(name=prefix + RACKET_HEAD, pos=head)
    body.add_site(name=prefix + "racket_grip")  # the dominant hand's grip point, the racket frame's origin
    if cfg.backhand == "two":
        body.add_site(name=prefix + RACKET_SECOND_GRIP, pos=frame.rotation.T @ (frame.second_grip - frame.grip))


def _add_racket_sensors(spec: mujoco.MjSpec, prefix: str) -> None:
    """Head centre, face normal, shaft axis and world velocities in sensordata, so they come out of
    every physics step (mujoco.rollout returns sensordata per step)."""
    for key, sensor in RACKET_SENSORS.items():
        spec.add_sensor(name=f"{prefix}{RACKET_HEAD}_{key}", type=sensor, objtype=mujoco.mjtObj.mjOBJ_SITE, objname=prefix + RACKET_HEAD)


def set_physics_options(spec: mujoco.MjSpec, timestep: float = 1.0 / 120.0) -> None:
    """The options the humanoid was tuned for; a world spec that attaches players needs them too
    (attach keeps the parent's options)."""
    spec.option.timestep = timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST


def build_spec(cfg: HumanoidConfig = HumanoidConfig(), prefix: str = "") -> mujoco.MjSpec:
    """One player (no ground, no lights): every element's name starts with `prefix`.

    Attach it into a world with world_spec.attach(spec, frame=...) or compile it as it is; the
    pelvis starts standing on z = 0 at the origin, facing +y.
    """
    _validate(cfg)
    spec = mujoco.MjSpec()
    spec.modelname = (prefix or "") + "humanoid"
    spec.compiler.degree = False
    set_physics_options(spec, cfg.timestep)
    offsets = joint_offsets(cfg.shape)
    prims = body_primitives(cfg.shape)
    density = cfg.shape.mass_kg / sum(p.volume() for p in prims)
    kp, kd = pd_gains(cfg)
    limited, ranges = hinge_limits_deg(cfg)
    ranges = np.radians(ranges)

    bodies: list[mujoco.MjsBody] = []
    for j, name in enumerate(JOINT_NAMES):
        if j == 0:
            body = spec.worldbody.add_body(name=prefix + name, pos=rest_positions(cfg.shape)[0])
            body.add_freejoint(name=prefix + ROOT_JOINT)
        else:
            body = bodies[PARENTS[j]].add_body(name=prefix + name, pos=offsets[j])
            for a, axis in enumerate(HINGE_AXES):  # added in order x, y, z: R_local = Rx Ry Rz
                body.add_joint(
                    name=f"{prefix}{name}_{axis}", type=mujoco.mjtJoint.mjJNT_HINGE, axis=np.eye(3)[a],
                    armature=cfg.armature, damping=kd[3 * (j - 1) + a], limited=int(limited[j - 1, a]), range=ranges[j - 1, a],
                )
        bodies.append(body)
    for k, prim in enumerate(prims):
        _add_primitive_geom(bodies[prim.joint], f"{prefix}{JOINT_NAMES[prim.joint]}_geom{k}", prim, density)
    _add_racket(bodies[dominant_wrist(cfg.handedness)], cfg, prefix)
    if cfg.racket_sensors:
        _add_racket_sensors(spec, prefix)

    for hinge, gain in zip(hinge_names(), kp):
        act = spec.add_actuator(name=prefix + hinge, target=prefix + hinge, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=gain)
        if cfg.torque_limit_rad is not None:
            act.forcelimited = 1
            act.forcerange = [-gain * cfg.torque_limit_rad, gain * cfg.torque_limit_rad]
    if cfg.residual_root_force:
        for k, rname in enumerate(RESIDUAL_NAMES):
            gear = [0.0] * 6
            gear[k] = cfg.residual_force_scale
            spec.add_actuator(name=prefix + rname, target=prefix + ROOT_JOINT, trntype=mujoco.mjtTrn.mjTRN_JOINT, gear=gear)
    return spec


def add_ground(spec: mujoco.MjSpec) -> None:
    """A ground plane (z = 0) and a light, for a standalone model."""
    spec.worldbody.add_geom(name="ground", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[20.0, 20.0, 0.1], rgba=[0.35, 0.45, 0.35, 1])
    spec.worldbody.add_light(name="sun", pos=[0, -3, 6], dir=[0, 0.4, -1], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)


def build_model(cfg: HumanoidConfig = HumanoidConfig()) -> mujoco.MjModel:
    """A standalone model of one player on a ground plane."""
    spec = build_spec(cfg)
    add_ground(spec)
    return spec.compile()


@dataclasses.dataclass(frozen=True)
class HumanoidLayout:
    """Where one player's pieces live in a compiled model (ids and addresses, skeleton order).

    qpos[root_qpos_adr : +3] is the pelvis position, [+3 : +7] its (w, x, y, z) orientation;
    qvel[root_dof_adr : +3] the pelvis's world linear velocity, [+3 : +6] its angular velocity in
    the pelvis frame. hinge_* hold joint 1 x, y, z, joint 2 x, ... (69 entries), the same order
    as tennislab.kinematics.fk.rotations_to_joint_angles(...)[1].reshape(..., 69).
    """

    prefix: str
    body_ids: np.ndarray
    root_joint_id: int
    root_qpos_adr: int
    root_dof_adr: int
    hinge_joint_ids: np.ndarray
    hinge_qpos_adr: np.ndarray
    hinge_dof_adr: np.ndarray
    pd_actuator_ids: np.ndarray
    residual_actuator_ids: np.ndarray
    """(6,) fx, fy, fz, tx, ty, tz; empty without residual root forces"""
    racket_body_id: int
    racket_head_site_id: int
    """site frame: x along the shaft, z the face normal, origin the head centre"""
    racket_head_geom_id: int
    racket_second_grip_site_id: int
    """-1 for a one-handed backhand"""
    racket_sensor_adr: dict[str, int]
    """RACKET_SENSORS key -> first of its 3 sensordata entries; empty without racket sensors.
    MuJoCo evaluates sensors at the start of mj_step, i.e. for the state before that step."""

    @classmethod
    def from_model(cls, model: mujoco.MjModel, prefix: str = "") -> "HumanoidLayout":
        """Look the player up by name; `prefix` is the full prefix its names carry in `model`."""

        def find(kind: mujoco.mjtObj, name: str, required: bool = True) -> int:
            i = mujoco.mj_name2id(model, kind, prefix + name)
            if i < 0 and required:
                raise UserError(f"model has no {kind.name[6:].lower()} named {prefix + name!r}: wrong prefix?")
            return i

        hinges = hinge_names()
        hinge_ids = np.array([find(mujoco.mjtObj.mjOBJ_JOINT, n) for n in hinges])
        root = find(mujoco.mjtObj.mjOBJ_JOINT, ROOT_JOINT)
        residual = [find(mujoco.mjtObj.mjOBJ_ACTUATOR, n, required=False) for n in RESIDUAL_NAMES]
        return cls(
            prefix=prefix,
            body_ids=np.array([find(mujoco.mjtObj.mjOBJ_BODY, n) for n in JOINT_NAMES]),
            root_joint_id=root,
            root_qpos_adr=int(model.jnt_qposadr[root]),
            root_dof_adr=int(model.jnt_dofadr[root]),
            hinge_joint_ids=hinge_ids,
            hinge_qpos_adr=model.jnt_qposadr[hinge_ids].copy(),
            hinge_dof_adr=model.jnt_dofadr[hinge_ids].copy(),
            pd_actuator_ids=np.array([find(mujoco.mjtObj.mjOBJ_ACTUATOR, n) for n in hinges]),
            residual_actuator_ids=np.array([i for i in residual if i >= 0], dtype=np.int64),
            racket_body_id=find(mujoco.mjtObj.mjOBJ_BODY, RACKET_BODY),
            racket_head_site_id=find(mujoco.mjtObj.mjOBJ_SITE, RACKET_HEAD),
            racket_head_geom_id=find(mujoco.mjtObj.mjOBJ_GEOM, RACKET_HEAD),
            racket_second_grip_site_id=find(mujoco.mjtObj.mjOBJ_SITE, RACKET_SECOND_GRIP, required=False),
            racket_sensor_adr={
                key: int(model.sensor_adr[i])
                for key in RACKET_SENSORS
                if (i := find(mujoco.mjtObj.mjOBJ_SENSOR, f"{RACKET_HEAD}_{key}", required=False)) >= 0
            },
        )

    def set_pose(self, qpos: np.ndarray, root_pos: np.ndarray, root_quat: np.ndarray, angles: np.ndarray) -> None:
        """Write a pose into qpos (..., nq) in place: root (...,3), quat (...,4), angles (..., 69)."""
        qpos[..., self.root_qpos_adr : self.root_qpos_adr + 3] = root_pos
        qpos[..., self.root_qpos_adr + 3 : self.root_qpos_adr + 7] = root_quat
        qpos[..., self.hinge_qpos_adr] = angles

    def get_pose(self, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(root position (...,3), root quaternion (...,4), hinge angles (...,69)) from qpos (..., nq)."""
        a = self.root_qpos_adr
        return qpos[..., a : a + 3], qpos[..., a + 3 : a + 7], qpos[..., self.hinge_qpos_adr]
