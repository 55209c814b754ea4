import mujoco
import pytest

from tennislab.court.scene import court_model


@pytest.fixture(scope="session")
def hard_court() -> mujoco.MjModel:
    return court_model("hard")


@pytest.fixture(scope="session")
def marker_model() -> mujoco.MjModel:
    """One flat-lit red sphere on a black background, moved through mocap_pos."""
    spec = mujoco.MjSpec()
    spec.visual.headlight.ambient = [1, 1, 1]
    spec.visual.headlight.diffuse = [0, 0, 0]
    body = spec.worldbody.add_body(name="marker", mocap=True)
    body.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[1, 0, 0], rgba=[1, 0, 0, 1])
    return spec.compile()
