"""A small articulated test model: a free capsule torso with a three-link arm ending in a racket site.

Three hinges per link, position actuators with damping on the joints (as the humanoid does), a
floor, and the racket sensors the ball loop needs. The core must work on any model; this one keeps
the tests fast and independent of the humanoid builder.
"""

import mujoco
import numpy as np
import pytest

from tennislab.sim.core import add_racket_sensors

RACKET_SITE = "racket_head"


def chain_spec(links: int = 3, kp: float = 200.0, damping: float = 20.0) -> mujoco.MjSpec:
    spec = mujoco.MjSpec()
    spec.option.timestep = 1 / 120
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[5, 5, 0.1], friction=[1.0, 0.005, 0.0001])
    # away from the net plane (y = 0), which the ball flight model treats as a net
    torso = spec.worldbody.add_body(name="torso", pos=[0, -5.0, 1.0])
    torso.add_freejoint(name="root")
    torso.add_geom(type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[0.1, 0.3, 0], density=900)
    parent = torso
    for i in range(links):
        link = parent.add_body(name=f"link{i}", pos=[0.15 if i == 0 else 0.3, 0, 0.2 if i == 0 else 0])
        for axis_index, axis in enumerate(np.eye(3)):
            name = f"link{i}_{'xyz'[axis_index]}"
            link.add_joint(
                name=name, type=mujoco.mjtJoint.mjJNT_HINGE, axis=axis, range=[-1.5, 1.5], limited=True,
                damping=damping, armature=0.02,
            )
            act = spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
            act.set_to_position(kp=kp)
            act.ctrlrange = [-1.5, 1.5]
            act.ctrllimited = True
        link.add_geom(type=mujoco.mjtGeom.mjGEOM_CAPSULE, fromto=[0, 0, 0, 0.3, 0, 0], size=[0.04, 0, 0], density=900)
        parent = link
    parent.add_site(name=RACKET_SITE, pos=[0.3, 0, 0])
    add_racket_sensors(spec, RACKET_SITE)
    return spec


@pytest.fixture(scope="session")
def chain_model() -> mujoco.MjModel:
    return chain_spec().compile()
