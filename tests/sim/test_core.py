import mujoco
import numpy as np
import pytest

from tennislab.errors import UserError
from tennislab.sim.core import BatchedSim, RacketSite, SimConfig

from .conftest import RACKET_SITE


def _random_ctrl(model, n, rng):
    lo, hi = model.actuator_ctrlrange.T
    return rng.uniform(lo, hi, (n, model.nu))


def _sim(model, n=6, hz=120, **kw):
    return BatchedSim(model, SimConfig(num_worlds=n, physics_hz=hz, nthread=2, **kw), rackets=[RacketSite(RACKET_SITE)])


def test_subset_reset_leaves_other_worlds_bit_identical(chain_model):
    rng = np.random.default_rng(1)
    controls = [_random_ctrl(chain_model, 6, rng) for _ in range(6)]
    with _sim(chain_model) as reference, _sim(chain_model) as sim:
        for ctrl in controls[:3]:
            reference.step(ctrl)
            sim.step(ctrl)
        mask = np.array([False, True, False, False, True, False])
        qpos = np.tile(chain_model.qpos0, (2, 1))
        qpos[:, 2] = 1.5
        sim.reset(mask, qpos, np.zeros(chain_model.nv))
        after_reset = sim.get_state()
        np.testing.assert_array_equal(after_reset.qpos[mask], qpos)
        np.testing.assert_array_equal(after_reset.time[mask], 0.0)
        for ctrl in controls[3:]:
            reference.step(ctrl)
            sim.step(ctrl)
        ref, got = reference.get_state(), sim.get_state()
        keep = ~mask
        for field in ("time", "qpos", "qvel", "act"):
            np.testing.assert_array_equal(getattr(got, field)[keep], getattr(ref, field)[keep])
        assert not np.array_equal(got.qpos[mask], ref.qpos[mask])
        np.testing.assert_allclose(got.time[mask], 3 / 30)


def test_a_trial_step_is_bit_identical_to_the_step_and_changes_nothing(chain_model):
    """`trial` is the physics world's look ahead (the face aim): it must be the step that follows
    for the worlds it tries, one ctrl row each, and leave every world where it was."""
    rng = np.random.default_rng(2)
    with _sim(chain_model) as sim:
        sim.step(_random_ctrl(chain_model, 6, rng))
        ctrl = _random_ctrl(chain_model, 6, rng)
        state = sim.full_state()
        worlds = np.array([4, 1])
        tried = sim.trial(worlds, ctrl[worlds])
        np.testing.assert_array_equal(sim.full_state(), state)
        assert sim.trial(np.array([], int), ctrl[:0]).shape == (0, chain_model.nq)
        sim.step(ctrl)
        np.testing.assert_array_equal(tried, sim.get_state().qpos[worlds])


def test_a_restored_snapshot_steps_on_bit_identically_and_only_in_its_worlds(chain_model):
    """`set_full_state` is what a physics-world replay starts from (`control.physics.BodySnapshot`):
    the worlds put back must play the same step again, exactly, and the others stay as they were."""
    rng = np.random.default_rng(4)
    with _sim(chain_model) as sim:
        sim.step(_random_ctrl(chain_model, 6, rng))
        snapshot, ctrl = sim.full_state(), _random_ctrl(chain_model, 6, rng)
        sim.step(ctrl)
        stepped = sim.full_state()
        sim.step(_random_ctrl(chain_model, 6, rng))
        moved_on = sim.full_state()
        mask = np.array([True, False, True, False, False, True])
        sim.set_full_state(mask, snapshot[mask])
        np.testing.assert_array_equal(sim.full_state()[mask], snapshot[mask])
        np.testing.assert_array_equal(sim.full_state()[~mask], moved_on[~mask])
        sim.step(ctrl)
        np.testing.assert_array_equal(sim.full_state()[mask], stepped[mask])
        with pytest.raises(ValueError, match="state"):
            sim.set_full_state(mask, snapshot[:2])


@pytest.mark.parametrize("hz", [120, 360])
def test_batched_step_equals_sequential_mj_step(chain_model, hz):
    """Each world matches its own mj_step loop (qacc_warmstart cleared per control step, as rollout does)."""
    rng = np.random.default_rng(2)
    n, steps = 4, 5
    controls = [_random_ctrl(chain_model, n, rng) for _ in range(steps)]
    with _sim(chain_model, n=n, hz=hz) as sim:
        for ctrl in controls:
            sim.step(ctrl)
        got = sim.get_state()
    model = sim.model
    substeps = hz // 30
    for w in range(n):
        data = mujoco.MjData(model)
        for ctrl in controls:
            data.qacc_warmstart[:] = 0
            data.ctrl[:] = ctrl[w]
            for _ in range(substeps):
                mujoco.mj_step(model, data)
        np.testing.assert_array_equal(got.qpos[w], data.qpos)
        np.testing.assert_array_equal(got.qvel[w], data.qvel)
        assert got.time[w] == pytest.approx(data.time)
    assert not np.allclose(got.qpos[0], got.qpos[1]), "different controls must give different worlds"


def test_warmstart_reset_stays_close_to_plain_mj_step(chain_model):
    """Clearing the warmstart each control step changes the solution only at solver tolerance."""
    rng = np.random.default_rng(3)
    ctrl = _random_ctrl(chain_model, 1, rng)
    with _sim(chain_model, n=1) as sim:
        for _ in range(10):
            sim.step(ctrl)
        got = sim.get_state()
    data = mujoco.MjData(sim.model)
    data.ctrl[:] = ctrl[0]
    for _ in range(40):
        mujoco.mj_step(sim.model, data)
    np.testing.assert_allclose(got.qpos[0], data.qpos, atol=1e-6)


@pytest.mark.parametrize("poison", ["nan", "huge"])
def test_unstable_world_is_reset_and_counted_while_others_continue(chain_model, poison, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo logs its instability warning to ./MUJOCO_LOG.TXT
    rng = np.random.default_rng(4)
    controls = [_random_ctrl(chain_model, 5, rng) for _ in range(4)]
    with _sim(chain_model, n=5) as reference, _sim(chain_model, n=5) as sim:
        start = sim.get_state()
        for ctrl in controls[:2]:
            reference.step(ctrl)
            sim.step(ctrl)
        # Corrupt world 2's velocity behind the API's back, as a blow-up would.
        sim._state[2, sim.layout.qvel.start + 7] = np.nan if poison == "nan" else 1e7
        info = sim.step(controls[2])
        reference.step(controls[2])
        assert info.unstable.tolist() == [False, False, True, False, False]
        assert sim.unstable_total == 1
        state = sim.get_state()
        np.testing.assert_array_equal(state.qpos[2], start.qpos[2])
        assert state.time[2] == 0.0
        info = sim.step(controls[3])
        reference.step(controls[3])
        assert not info.unstable.any() and sim.unstable_total == 1
        ref, got = reference.get_state(), sim.get_state()
        others = [0, 1, 3, 4]
        np.testing.assert_array_equal(got.qpos[others], ref.qpos[others])
        assert np.isfinite(got.qpos).all()


def test_bad_inputs_are_rejected(chain_model):
    with pytest.raises(UserError):
        SimConfig(physics_hz=100, control_hz=30)
    with _sim(chain_model, n=2) as sim:
        with pytest.raises(ValueError, match="ctrl"):
            sim.step(np.zeros((3, chain_model.nu)))
        with pytest.raises(ValueError, match="non-finite"):
            sim.reset(np.array([True, False]), np.full(chain_model.nq, np.nan), np.zeros(chain_model.nv))
        with pytest.raises(ValueError, match="mask"):
            sim.reset(np.array([1, 0]), chain_model.qpos0, np.zeros(chain_model.nv))


def test_racket_push_rerolls_only_after_the_contact_step(chain_model):
    """An impulse at substep j changes world 1 from step j on; earlier substeps and world 0 are untouched,
    and the result equals an mj_step loop holding the wrench through step j."""
    rng = np.random.default_rng(5)
    ctrl = _random_ctrl(chain_model, 2, rng)
    j, impulse = 2, np.array([[0.0, 1.5, 0.5]])
    with _sim(chain_model, n=2) as sim:
        sim.step(ctrl)
        start = sim.full_state()
        sim._control[:] = ctrl[:, None, :]
        sim._pushes = []
        sim._rollout(slice(None), sim._control, mujoco.mjtState.mjSTATE_CTRL.value)
        before_states, before_sensors = sim._states.copy(), sim._sensors.copy()
        point = sim._sensors[[1], j, sim.rackets[0].pos_adr : sim.rackets[0].pos_adr + 3]
        sim._push_rackets(np.array([1]), j, np.array([0]), impulse, point)
        np.testing.assert_array_equal(sim._states[0], before_states[0])
        np.testing.assert_array_equal(sim._states[1, :j], before_states[1, :j])
        np.testing.assert_array_equal(sim._sensors[1, : j + 1], before_sensors[1, : j + 1])
        assert not np.allclose(sim._states[1, j], before_states[1, j])
        model, probe = sim.model, sim.rackets[0]
        data = mujoco.MjData(model)
        mujoco.mj_setState(model, data, start[1], mujoco.mjtState.mjSTATE_FULLPHYSICS.value)
        data.ctrl[:] = ctrl[1]
        for step_index in range(sim.cfg.substeps):
            data.xfrc_applied[:] = 0
            if step_index == j:
                mujoco.mj_forward(model, data)
                force = impulse[0] / sim.cfg.dt
                data.xfrc_applied[probe.body_id] = np.r_[force, np.cross(point[0] - data.xipos[probe.body_id], force)]
            mujoco.mj_step(model, data)
        lay = sim.layout
        np.testing.assert_allclose(sim._states[1, -1, lay.qpos], data.qpos, rtol=0, atol=1e-12)
        np.testing.assert_allclose(sim._states[1, -1, lay.qvel], data.qvel, rtol=0, atol=1e-9)
