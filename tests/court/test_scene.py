"""The court scene: every line where geometry puts it, a sagging net, only the ground collides."""

import mujoco
import numpy as np
import pytest

from tennislab.court.geometry import NET_POST_X, court_lines, net_height
from tennislab.court.scene import LINE_TOP_Z, SURFACES, add_ball_marker, add_court, court_model
from tennislab.errors import UserError


@pytest.fixture(scope="module")
def model():
    return court_model("hard")


def _geom(model, name):
    return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)


def test_every_line_is_a_box_covering_its_segment(model):
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    for line in court_lines():
        gid = _geom(model, f"court_line_{line.name}")
        assert gid >= 0, line.name
        half = model.geom_size[gid]
        axis = data.geom_xmat[gid].reshape(3, 3)[:, 0]   # the box's long axis in the world
        centre = data.geom_xpos[gid]
        ends = sorted([tuple(np.round(centre[:2] + s * half[0] * axis[:2], 6)) for s in (-1, 1)])
        assert np.allclose(ends, sorted([line.start, line.end]), atol=1e-6), line.name
        assert half[1] * 2 == pytest.approx(line.width)
        assert centre[2] + half[2] == pytest.approx(LINE_TOP_Z)


def test_only_the_ground_collides(model):
    ground = _geom(model, "ground")
    colliding = np.nonzero((model.geom_contype != 0) | (model.geom_conaffinity != 0))[0]
    assert colliding.tolist() == [ground]
    assert model.geom_type[ground] == mujoco.mjtGeom.mjGEOM_PLANE


def test_net_band_follows_the_sagging_cord(model):
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    gid = _geom(model, "court_net_band")
    mesh = model.geom_dataid[gid]
    start, count = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
    local = model.mesh_vert[start:start + count]
    world = local @ data.geom_xmat[gid].reshape(3, 3).T + data.geom_xpos[gid]
    xs = np.unique(np.round(world[:, 0], 6))
    tops = np.array([world[np.isclose(world[:, 0], x, atol=1e-6), 2].max() for x in xs])
    assert xs.min() == pytest.approx(-NET_POST_X) and xs.max() == pytest.approx(NET_POST_X)
    assert np.allclose(tops, net_height(xs), atol=1e-5)
    assert tops.min() == pytest.approx(0.914, abs=1e-3)  # the sag: lowest at the centre strap


def test_surface_presets_colour_the_court_differently():
    colours = {}
    for surface in SURFACES:
        m = court_model(surface)
        mat = m.geom_matid[_geom(m, "court_surface")]
        colours[surface] = tuple(np.round(m.mat_rgba[mat][:3], 3))
    assert len(set(colours.values())) == len(SURFACES)
    r, g, b = colours["clay"]
    assert r > g > b  # terracotta
    r, g, b = colours["hard"]
    assert b > r  # blue


def test_unknown_surface_is_a_user_error():
    with pytest.raises(UserError, match="unknown court surface 'carpet'"):
        add_court(mujoco.MjSpec(), "carpet")


def test_ball_marker_is_a_visual_mocap_body():
    spec = mujoco.MjSpec()
    add_court(spec, "grass")
    add_ball_marker(spec)
    m = spec.compile()
    assert m.nmocap == 1
    gid = _geom(m, "ball_geom")
    assert m.geom_contype[gid] == 0 and m.geom_conaffinity[gid] == 0
    assert m.body_mocapid[m.geom_bodyid[gid]] == 0
