import itertools

import mujoco
import numpy as np
import pytest
import torch

from tennislab.errors import UserError
from tennislab.humanoid.builder import (
    NUM_HINGES,
    RACKET_SENSORS,
    HumanoidConfig,
    HumanoidLayout,
    add_ground,
    build_model,
    build_spec,
    pd_gains,
    set_physics_options,
)
from tennislab.humanoid.racket import MIRROR_X, RacketConfig, dominant_wrist, racket_head_world
from tennislab.humanoid.skeleton import JOINT_INDEX, MIRROR, NUM_JOINTS, BodyShape, joint_offsets
from tennislab.kinematics.fk import forward_kinematics, joint_angles_to_rotations
from tennislab.kinematics.rotations import quat_geodesic

ODD_SHAPE = BodyShape(height_m=1.72, mass_kg=68.0, leg_scale=1.08, arm_scale=0.95, torso_scale=1.05, shoulder_width_scale=1.1, girth_scale=0.9)


def _random_qpos(model: mujoco.MjModel, layout: HumanoidLayout, n: int, seed: int, spread: float = np.pi) -> np.ndarray:
    rng = np.random.default_rng(seed)
    qpos = np.tile(model.qpos0, (n, 1))
    quat = rng.normal(size=(n, 4))
    layout.set_pose(qpos, rng.uniform(-3, 3, size=(n, 3)), quat / np.linalg.norm(quat, axis=1, keepdims=True), rng.uniform(-spread, spread, size=(n, NUM_HINGES)))
    return qpos


def _kinematics(model: mujoco.MjModel, qpos: np.ndarray) -> list[mujoco.MjData]:
    out = []
    for q in qpos:
        d = mujoco.MjData(model)
        d.qpos[:] = q
        mujoco.mj_kinematics(model, d)
        out.append(d)
    return out


def _torch_fk(layout: HumanoidLayout, qpos: np.ndarray, shape: BodyShape):
    root, quat, angles = (torch.as_tensor(x) for x in layout.get_pose(qpos))
    rotations = joint_angles_to_rotations(quat, angles.reshape(-1, NUM_JOINTS - 1, 3))
    return forward_kinematics(root, rotations, joint_offsets(shape))


@pytest.mark.parametrize("shape,handedness", [(BodyShape(), "right"), (ODD_SHAPE, "left")])
def test_torch_fk_matches_mujoco_at_random_poses(shape, handedness):
    model = build_model(HumanoidConfig(shape=shape, handedness=handedness))
    layout = HumanoidLayout.from_model(model)
    qpos = _random_qpos(model, layout, 16, seed=1)
    pos, world = _torch_fk(layout, qpos, shape)
    datas = _kinematics(model, qpos)
    xpos = np.stack([d.xpos[layout.body_ids] for d in datas])
    xquat = torch.as_tensor(np.stack([d.xquat[layout.body_ids] for d in datas]))
    assert np.abs(pos.numpy() - xpos).max() < 1e-5
    assert quat_geodesic(world, xquat).max() < 1e-5


@pytest.mark.parametrize("handedness,grip", list(itertools.product(["right", "left"], ["eastern", "semi_western"])))
def test_racket_head_site_follows_the_wrist(handedness, grip):
    cfg = HumanoidConfig(handedness=handedness, grip=grip)
    model = build_model(cfg)
    layout = HumanoidLayout.from_model(model)
    rest = mujoco.MjData(model)
    mujoco.mj_kinematics(model, rest)
    rest_head = rest.site_xpos[layout.racket_head_site_id].copy()
    qpos = _random_qpos(model, layout, 6, seed=2)
    pos, world = _torch_fk(layout, qpos, cfg.shape)
    centre, normal, axis = racket_head_world(pos, world, cfg.racket, handedness, grip, cfg.shape)
    for i, d in enumerate(_kinematics(model, qpos)):
        site = layout.racket_head_site_id
        np.testing.assert_allclose(d.site_xpos[site], centre[i].numpy(), atol=1e-5)
        frame = d.site_xmat[site].reshape(3, 3)
        np.testing.assert_allclose(frame[:, 2], normal[i].numpy(), atol=1e-6)
        np.testing.assert_allclose(frame[:, 0], axis[i].numpy(), atol=1e-6)
        # the racket moved with the wrist: it is not where the rest pose puts it
        assert np.linalg.norm(d.site_xpos[site] - rest_head) > 0.1
        # the head geom is centred on the site
        np.testing.assert_allclose(d.geom_xpos[layout.racket_head_geom_id], d.site_xpos[site], atol=1e-9)


def _mirror_qpos(right: HumanoidLayout, left: HumanoidLayout, qpos: np.ndarray, nq: int) -> np.ndarray:
    root, quat, angles = right.get_pose(qpos)
    angles = angles.reshape(-1, NUM_JOINTS - 1, 3)
    mirrored = np.empty_like(angles)
    for j in range(1, NUM_JOINTS):
        a, b, c = angles[:, j - 1].T
        mirrored[:, MIRROR[j] - 1] = np.stack([a, -b, -c], axis=1)
    out = np.zeros((qpos.shape[0], nq))
    left.set_pose(out, root * [-1, 1, 1], quat * [1, 1, -1, -1], mirrored.reshape(-1, NUM_HINGES))
    return out


def test_left_handed_build_is_the_mirror_of_the_right_handed_one():
    cfg = HumanoidConfig(shape=ODD_SHAPE, grip="semi_western", backhand="two")
    right_model = build_model(cfg)
    left_model = build_model(HumanoidConfig(shape=ODD_SHAPE, grip="semi_western", backhand="two", handedness="left"))
    right, left = HumanoidLayout.from_model(right_model), HumanoidLayout.from_model(left_model)
    qpos = _random_qpos(right_model, right, 5, seed=3, spread=1.0)
    mirrored = _mirror_qpos(right, left, qpos, left_model.nq)
    swap = list(MIRROR)
    np.testing.assert_allclose(left_model.body_mass[left.body_ids], right_model.body_mass[right.body_ids][swap], atol=1e-12)
    np.testing.assert_allclose(left_model.body_inertia[left.body_ids], right_model.body_inertia[right.body_ids][swap], atol=1e-12)
    np.testing.assert_allclose(left_model.body_inertia[left.racket_body_id], right_model.body_inertia[right.racket_body_id], atol=1e-12)
    for dr, dl in zip(_kinematics(right_model, qpos), _kinematics(left_model, mirrored)):
        np.testing.assert_allclose(dl.xpos[left.body_ids], (dr.xpos[right.body_ids] @ MIRROR_X)[swap], atol=1e-9)
        # centres of mass catch any asymmetry of the geoms
        np.testing.assert_allclose(dl.xipos[left.body_ids], (dr.xipos[right.body_ids] @ MIRROR_X)[swap], atol=1e-9)
        for site in ("racket_head_site_id", "racket_second_grip_site_id"):
            np.testing.assert_allclose(dl.site_xpos[getattr(left, site)], MIRROR_X @ dr.site_xpos[getattr(right, site)], atol=1e-9)
        np.testing.assert_allclose(dl.xipos[left.racket_body_id], MIRROR_X @ dr.xipos[right.racket_body_id], atol=1e-9)
    # the wrist and elbow limits move to the left arm, mirrored (y and z turns change sign)
    for part in ("Wrist", "Elbow"):
        rj, lj = JOINT_INDEX["R_" + part] - 1, JOINT_INDEX["L_" + part] - 1
        r_range = right_model.jnt_range[right.hinge_joint_ids[3 * rj : 3 * rj + 3]]
        l_range = left_model.jnt_range[left.hinge_joint_ids[3 * lj : 3 * lj + 3]]
        np.testing.assert_allclose(l_range[0], r_range[0])
        np.testing.assert_allclose(l_range[1:], -r_range[1:, ::-1])
        assert right_model.jnt_limited[right.hinge_joint_ids[3 * rj : 3 * rj + 3]].any()
        assert not left_model.jnt_limited[left.hinge_joint_ids[3 * rj : 3 * rj + 3]].any()


def test_wrist_and_elbow_limits_are_facts_md_converted_from_smpl_axes():
    model = build_model(HumanoidConfig())
    layout = HumanoidLayout.from_model(model)
    wrist = 3 * (JOINT_INDEX["R_Wrist"] - 1)
    elbow = 3 * (JOINT_INDEX["R_Elbow"] - 1)
    deg = np.degrees(model.jnt_range[layout.hinge_joint_ids])
    # SMPL x [-90, 10] -> our x [-10, 90]; SMPL y (up) +-45 -> our z; SMPL z (forward) +-90 -> our y
    np.testing.assert_allclose(deg[wrist : wrist + 3], [[-10, 90], [-90, 90], [-45, 45]])
    np.testing.assert_allclose(deg[elbow], [-90, 180])
    assert model.jnt_limited[layout.hinge_joint_ids].sum() == 4


@pytest.mark.parametrize("handedness,backhand,grip,residual", list(itertools.product(["right", "left"], ["one", "two"], ["eastern", "semi_western"], [True, False])))
def test_every_option_combination_compiles_with_the_right_mass_and_actuators(handedness, backhand, grip, residual):
    racket = RacketConfig(mass_kg=0.32)
    cfg = HumanoidConfig(shape=ODD_SHAPE, handedness=handedness, backhand=backhand, grip=grip, racket=racket, residual_root_force=residual)
    model = build_model(cfg)
    layout = HumanoidLayout.from_model(model)
    assert model.nq == 7 + NUM_HINGES and model.nv == 6 + NUM_HINGES
    assert model.nu == NUM_HINGES + (6 if residual else 0)
    assert len(layout.residual_actuator_ids) == (6 if residual else 0)
    assert (layout.racket_second_grip_site_id >= 0) == (backhand == "two")
    assert model.body_mass[layout.body_ids].sum() == pytest.approx(ODD_SHAPE.mass_kg, rel=1e-9)
    assert model.body_mass[layout.racket_body_id] == pytest.approx(0.32)
    assert model.body_parentid[layout.racket_body_id] == layout.body_ids[dominant_wrist(handedness)]
    kp, kd = pd_gains(cfg)
    np.testing.assert_allclose(model.actuator_gainprm[layout.pd_actuator_ids, 0], kp)
    np.testing.assert_allclose(model.actuator_biasprm[layout.pd_actuator_ids, 1], -kp)
    np.testing.assert_allclose(model.dof_damping[layout.hinge_dof_adr], kd)
    np.testing.assert_allclose(model.dof_armature[layout.hinge_dof_adr], 0.02)
    assert model.opt.timestep == pytest.approx(1 / 120)


def test_rest_pose_stands_on_the_ground_and_only_touches_it():
    model = build_model(HumanoidConfig(shape=ODD_SHAPE))
    d = mujoco.MjData(model)
    mujoco.mj_forward(model, d)
    layout = HumanoidLayout.from_model(model)
    feet = [layout.body_ids[JOINT_INDEX[n]] for n in ("L_Ankle", "R_Ankle")]
    foot_geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] in feet]
    soles = [d.geom_xpos[g, 2] - model.geom_size[g, 2] for g in foot_geoms]
    np.testing.assert_allclose(soles, 0.0, atol=1e-9)
    # self-collision off: no contact but foot-ground even with the arms folded onto the trunk
    d.qpos[layout.hinge_qpos_adr[3 * (JOINT_INDEX["R_Elbow"] - 1) + 2]] = 2.5
    d.qpos[layout.root_qpos_adr + 2] -= 0.001
    mujoco.mj_forward(model, d)
    ground = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "ground")
    assert d.ncon > 0 and all(ground in (c.geom1, c.geom2) for c in d.contact[: d.ncon])


def _hold_pose(gravity: bool) -> tuple[float, float]:
    """Max hinge error (rad) and max final hinge speed after 2 s of PD on a held pose, root welded."""
    spec = build_spec(HumanoidConfig(residual_root_force=False))
    add_ground(spec)
    spec.body("Pelvis").pos = [0.0, 0.0, 2.0]  # feet well off the ground
    spec.add_equality(type=mujoco.mjtEq.mjEQ_WELD, name1="Pelvis", objtype=mujoco.mjtObj.mjOBJ_BODY, data=[0.0, 0.0, 2.0] + [0.0] * 7 + [1.0, 0.0])
    if not gravity:
        spec.option.gravity = [0.0, 0.0, 0.0]
    model = spec.compile()
    layout = HumanoidLayout.from_model(model)
    rng = np.random.default_rng(4)
    lo, hi = model.jnt_range[layout.hinge_joint_ids].T
    target = np.clip(rng.uniform(-0.6, 0.6, NUM_HINGES), np.where(model.jnt_limited[layout.hinge_joint_ids], lo + 0.05, -9), np.where(model.jnt_limited[layout.hinge_joint_ids], hi - 0.05, 9))
    d = mujoco.MjData(model)
    d.qpos[layout.hinge_qpos_adr] = target
    d.ctrl[layout.pd_actuator_ids] = target
    worst = 0.0
    for _ in range(240):
        mujoco.mj_step(model, d)
        worst = max(worst, float(np.abs(d.qpos[layout.hinge_qpos_adr] - target).max()))
    assert np.isfinite(d.qpos).all()
    return worst, float(np.abs(d.qvel[layout.hinge_dof_adr]).max())


def test_pd_holds_a_pose_under_gravity_with_the_root_welded():
    error, speed = _hold_pose(gravity=True)
    # steady-state sag is torque / kp: a ~12 kg leg at 0.2 m on kp 500 is ~0.05 rad
    assert error < 0.15 and speed < 0.05
    error_no_gravity, _ = _hold_pose(gravity=False)
    assert error_no_gravity < 1e-3 < error


def test_random_pd_targets_stay_stable_at_120_hz():
    model = build_model(HumanoidConfig())
    layout = HumanoidLayout.from_model(model)
    d = mujoco.MjData(model)
    rng = np.random.default_rng(5)
    for step in range(360):
        if step % 4 == 0:  # a new target every 30 Hz control step
            d.ctrl[layout.pd_actuator_ids] = d.qpos[layout.hinge_qpos_adr] + rng.uniform(-np.pi / 2, np.pi / 2, NUM_HINGES)
            d.ctrl[layout.residual_actuator_ids] = rng.uniform(-1, 1, 6)
        mujoco.mj_step(model, d)
    assert np.isfinite(d.qpos).all() and np.abs(d.qvel).max() < 200
    assert d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number == 0


def test_two_players_attach_into_one_world_with_their_own_layouts():
    world = mujoco.MjSpec()
    set_physics_options(world)
    add_ground(world)
    for name, y, hand in (("near/", -12.0, "right"), ("far/", 12.0, "left")):
        frame = world.worldbody.add_frame(pos=[0, y, 0])
        world.attach(build_spec(HumanoidConfig(handedness=hand)), prefix=name, frame=frame)
    model = world.compile()
    layouts = [HumanoidLayout.from_model(model, p) for p in ("near/", "far/")]
    assert model.nu == 2 * (NUM_HINGES + 6)
    assert len(set(layouts[0].hinge_qpos_adr) | set(layouts[1].hinge_qpos_adr)) == 2 * NUM_HINGES
    d = mujoco.MjData(model)
    mujoco.mj_forward(model, d)
    assert d.xpos[layouts[0].body_ids[0], 1] == pytest.approx(-12.0)
    assert d.xpos[layouts[1].body_ids[0], 1] == pytest.approx(12.0)
    qpos = _random_qpos(model, layouts[0], 1, seed=6)
    layouts[1].set_pose(qpos, *[x + 0 for x in layouts[0].get_pose(qpos)])
    (d,) = _kinematics(model, qpos)
    for layout in layouts:
        pos, _ = _torch_fk(layout, qpos, BodyShape())
        assert np.abs(pos[0].numpy() - d.xpos[layout.body_ids]).max() < 1e-5
    # angles stay radians through attach (the world's compiler defaults to degrees)
    single = build_model(HumanoidConfig(handedness="left"))
    np.testing.assert_allclose(model.jnt_range[layouts[1].hinge_joint_ids], single.jnt_range[HumanoidLayout.from_model(single).hinge_joint_ids])
    assert model.opt.timestep == pytest.approx(1 / 120)
    with pytest.raises(UserError):
        HumanoidLayout.from_model(model, "nobody/")


def test_bad_configs_are_user_errors():
    for cfg in (
        HumanoidConfig(handedness="both"),  # type: ignore[arg-type]
        HumanoidConfig(backhand="three"),  # type: ignore[arg-type]
        HumanoidConfig(shape=BodyShape(height_m=0.5)),
        HumanoidConfig(timestep=0.1),
        HumanoidConfig(wrist_limits_smpl_deg=((10.0, -10.0), (-45.0, 45.0), (-90.0, 90.0))),
    ):
        with pytest.raises(UserError):
            build_spec(cfg)


def test_racket_sensors_report_the_head_every_physics_step_in_rollout():
    from mujoco import rollout

    model = build_model(HumanoidConfig(grip="semi_western"))
    layout = HumanoidLayout.from_model(model)
    assert sorted(layout.racket_sensor_adr) == sorted(RACKET_SENSORS)
    d = mujoco.MjData(model)
    spec_full = mujoco.mjtState.mjSTATE_FULLPHYSICS
    initial = np.zeros(mujoco.mj_stateSize(model, spec_full))
    mujoco.mj_getState(model, d, initial, spec_full)
    rng = np.random.default_rng(7)
    ctrl = np.zeros((1, 30, model.nu))
    ctrl[..., layout.pd_actuator_ids] = rng.uniform(-1.0, 1.0, NUM_HINGES)  # a fast swing from rest
    states, sensors = rollout.rollout(model, d, initial[None], ctrl)
    a = layout.racket_sensor_adr
    head = sensors[0][:, a["pos"] : a["pos"] + 3]
    for t in (5, 17, 29):
        # sensors of step t describe the state before that step: the state stored after step t - 1
        mujoco.mj_setState(model, d, states[0, t - 1], spec_full)
        mujoco.mj_forward(model, d)
        site = layout.racket_head_site_id
        np.testing.assert_allclose(head[t], d.site_xpos[site], atol=1e-9)
        frame = d.site_xmat[site].reshape(3, 3)
        np.testing.assert_allclose(sensors[0, t, a["normal"] : a["normal"] + 3], frame[:, 2], atol=1e-9)
        np.testing.assert_allclose(sensors[0, t, a["axis"] : a["axis"] + 3], frame[:, 0], atol=1e-9)
        velocity = np.zeros(6)
        mujoco.mj_objectVelocity(model, d, mujoco.mjtObj.mjOBJ_SITE, site, velocity, 0)
        np.testing.assert_allclose(sensors[0, t, a["linvel"] : a["linvel"] + 3], velocity[3:], atol=1e-9)
        np.testing.assert_allclose(sensors[0, t, a["angvel"] : a["angvel"] + 3], velocity[:3], atol=1e-9)
    # and the velocity is the rate of change of the position
    linvel = sensors[0][:, a["linvel"] : a["linvel"] + 3]
    central = (head[2:] - head[:-2]) / (2 * model.opt.timestep)
    assert np.abs(linvel).max() > 1.0
    np.testing.assert_allclose(central[10:], linvel[11:-1], atol=0.1 * np.abs(linvel).max())
    assert HumanoidLayout.from_model(build_model(HumanoidConfig(racket_sensors=False))).racket_sensor_adr == {}


def test_torque_limit_clamps_pd_torque_to_kp_times_the_angle():
    model = build_model(HumanoidConfig(torque_limit_rad=0.5))
    layout = HumanoidLayout.from_model(model)
    kp, _ = pd_gains(HumanoidConfig())
    d = mujoco.MjData(model)
    d.ctrl[layout.pd_actuator_ids] = 2.0  # 2 rad from the rest pose on every hinge
    mujoco.mj_forward(model, d)
    np.testing.assert_allclose(d.actuator_force[layout.pd_actuator_ids], 0.5 * kp)
    unlimited = build_model(HumanoidConfig())
    assert not unlimited.actuator_forcelimited[layout.pd_actuator_ids].any()


def test_pose_velocities_equal_mujocos_differentiate_pos():
    from tennislab.kinematics.fk import pose_velocities, rotations_to_joint_angles

    model = build_model(HumanoidConfig())
    layout = HumanoidLayout.from_model(model)
    fps, frames = 30.0, 20
    t = np.arange(frames)[:, None] / fps
    rng = np.random.default_rng(8)
    # a smooth motion whose angles cross +-pi (the wrap) and a tumbling root
    angles = rng.uniform(-3, 3, (1, NUM_HINGES)) + rng.uniform(-4, 4, (1, NUM_HINGES)) * t
    angles[:, 1::3] = np.clip(angles[:, 1::3], -1.2, 1.2)  # keep the middle hinge off gimbal lock
    rotvec = np.array([0.3, -0.2, 0.5]) + np.array([2.0, -1.0, 3.0]) * t
    from scipy.spatial.transform import Rotation

    quat = Rotation.from_rotvec(rotvec).as_quat()[:, [3, 0, 1, 2]]
    qpos = np.tile(model.qpos0, (frames, 1))
    layout.set_pose(qpos, np.c_[np.sin(t), t, 1 + t**2], quat, angles)
    root, root_quat, hinge = (torch.as_tensor(x) for x in layout.get_pose(qpos))
    # the motion only knows rotations, whose angles come back wrapped into (-pi, pi]
    rotations = joint_angles_to_rotations(root_quat, hinge.reshape(frames, NUM_JOINTS - 1, 3))
    assert (rotations_to_joint_angles(rotations)[1].abs() <= np.pi).all() and hinge.abs().max() > 4
    linear, local, rates = pose_velocities(root, rotations, fps)
    for i in range(1, frames - 1):
        qvel = np.zeros(model.nv)
        mujoco.mj_differentiatePos(model, qvel, 2 / fps, qpos[i - 1], qpos[i + 1])
        a = layout.root_dof_adr
        np.testing.assert_allclose(linear[i].numpy(), qvel[a : a + 3], atol=1e-9)
        np.testing.assert_allclose(local[i].numpy(), qvel[a + 3 : a + 6], atol=1e-9)
        np.testing.assert_allclose(rates[i].reshape(-1).numpy(), qvel[layout.hinge_dof_adr], atol=1e-6)


@pytest.mark.slow
@pytest.mark.parametrize("torque_limit_rad,amplitude", [(None, 1.0), (1.0, np.pi / 2)])
def test_ten_second_episodes_of_random_pd_targets_stay_stable(torque_limit_rad, amplitude):
    """48 worlds x 10 s at 120 Hz, a new uniform random target on every hinge at 30 Hz."""
    from mujoco import rollout

    model = build_model(HumanoidConfig(torque_limit_rad=torque_limit_rad))
    layout = HumanoidLayout.from_model(model)
    full = mujoco.mjtState.mjSTATE_FULLPHYSICS
    initial = np.zeros(mujoco.mj_stateSize(model, full))
    mujoco.mj_getState(model, mujoco.MjData(model), initial, full)
    worlds, steps = 48, 1200
    rng = np.random.default_rng(9)
    ctrl = np.zeros((worlds, steps, model.nu))
    ctrl[..., layout.pd_actuator_ids] = np.repeat(rng.uniform(-amplitude, amplitude, (worlds, steps // 4, NUM_HINGES)), 4, axis=1)
    ctrl[..., layout.residual_actuator_ids] = np.repeat(rng.uniform(-1, 1, (worlds, steps // 4, 6)), 4, axis=1)
    states, _ = rollout.rollout(model, [mujoco.MjData(model) for _ in range(2)], np.tile(initial, (worlds, 1)), ctrl)
    qvel = states[..., 1 + model.nq : 1 + model.nq + model.nv]
    assert np.isfinite(states).all() and np.abs(qvel).max() < 200
