import json

import mujoco
import numpy as np
import pytest

from tennislab.errors import UserError
from tennislab.humanoid.builder import HumanoidConfig, HumanoidLayout, build_model
from tennislab.humanoid.export import ExportArgs, run
from tennislab.humanoid.skeleton import BodyShape


def test_exported_xml_reloads_as_the_same_model(tmp_path):
    cfg = HumanoidConfig(shape=BodyShape(height_m=1.7, mass_kg=65.0), handedness="left", grip="semi_western", backhand="one")
    out = tmp_path / "player.xml"
    run(ExportArgs(out=out, player=cfg))
    reloaded = mujoco.MjModel.from_xml_path(str(out))
    built = build_model(cfg)
    assert (reloaded.nq, reloaded.nv, reloaded.nu, reloaded.nsensor) == (built.nq, built.nv, built.nu, built.nsensor)
    np.testing.assert_allclose(reloaded.body_mass, built.body_mass, rtol=1e-4)  # XML keeps 6 digits
    np.testing.assert_allclose(reloaded.jnt_range, built.jnt_range, atol=1e-5)
    layout = HumanoidLayout.from_model(reloaded)
    rng = np.random.default_rng(0)
    datas = [mujoco.MjData(m) for m in (reloaded, built)]
    for d, m in zip(datas, (reloaded, built)):
        d.qpos[layout.hinge_qpos_adr] = rng.uniform(-1, 1, 69) if d is datas[0] else datas[0].qpos[layout.hinge_qpos_adr]
        mujoco.mj_kinematics(m, d)
    np.testing.assert_allclose(datas[0].site_xpos[layout.racket_head_site_id], datas[1].site_xpos[layout.racket_head_site_id], atol=1e-5)
    saved = json.loads((tmp_path / "player.config.json").read_text())
    assert saved["config"]["player"]["handedness"] == "left"


def test_bad_output_paths_are_user_errors(tmp_path):
    with pytest.raises(UserError):
        run(ExportArgs(out=tmp_path / "player.mjcf"))
    with pytest.raises(UserError):
        run(ExportArgs(out=tmp_path / "missing" / "player.xml"))
    assert not list(tmp_path.iterdir())
