"""Rendering to MP4 and PNG: playable files of the right size and length, the court visible."""

import imageio_ffmpeg
import mujoco
import numpy as np
import pytest
from PIL import Image

from tennislab.court.geometry import court_keypoints
from tennislab.court.scene import SURFACES, add_court, court_model
from tennislab.errors import UserError
from tennislab.viz import render as render_module
from tennislab.video.projection import project
from tennislab.viz.cameras import broadcast_camera, orbit_camera, orbit_path, projection_matrix
from tennislab.viz.render import FrameStates, RenderConfig, render_frames, render_png, render_video

SMALL = RenderConfig(width=160, height=90, progress=False)


def _decode(path):
    reader = imageio_ffmpeg.read_frames(str(path))
    meta = next(reader)
    w, h = meta["size"]
    frames = [np.frombuffer(f, np.uint8).reshape(h, w, 3) for f in reader]
    return meta, np.stack(frames)


def _colour_fraction(image, rgb, tol=12.0):
    return float((np.abs(image.astype(float) - np.asarray(rgb) * 255).max(axis=-1) < tol).mean())


def _ball_flight(n):
    t = np.linspace(0.0, 1.0, n)
    return np.stack([np.full(n, 1.0), -10.0 + 20.0 * t, 1.0 + 3.0 * t * (1 - t)], axis=1)


def test_short_render_is_a_playable_mp4_with_the_court_visible(hard_court, tmp_path):
    ball = _ball_flight(6)
    path = render_video(hard_court, FrameStates(mocap_pos=ball[:, None], trail=ball), broadcast_camera(),
                        tmp_path / "flight.mp4", SMALL)
    assert path.stat().st_size > 0
    meta, frames = _decode(path)
    assert frames.shape == (6, 90, 160, 3)
    assert meta["codec"] == "h264" and meta["pix_fmt"].startswith("yuv420p")
    assert meta["fps"] == pytest.approx(30.0)
    centre = frames[:, 35:75, 50:110]          # below the net, inside the court
    assert _colour_fraction(centre.mean(axis=0), SURFACES["hard"].court, tol=15) > 0.5
    assert not list(tmp_path.glob(".*"))      # no temporary file left behind


def test_png_shows_the_preset_colours_and_lines_where_projected(tmp_path):
    cam = broadcast_camera()
    width, height = 960, 540   # lines 1.5-3 px wide
    config = RenderConfig(width=width, height=height, shadows=False)
    for surface in ("hard", "clay"):
        path = render_png(court_model(surface), cam, tmp_path / f"{surface}.png", config)
        image = np.asarray(Image.open(path).convert("RGB"))
        assert image.shape == (height, width, 3)
        style = SURFACES[surface]
        # a horizontal surface renders at exactly its colour (lights calibrated so)
        assert np.abs(image[390, 300].astype(float) - np.asarray(style.court) * 255).max() <= 3
        assert np.abs(image[510, 480].astype(float) - np.asarray(style.surround) * 255).max() <= 3
        # near-side keypoints (line corners, at the lines' outer edges): a line-coloured pixel within 1 px
        P = projection_matrix(cam, width, height)
        near = court_keypoints()[[2, 3, 5, 7, 10, 11, 13]]
        for u, v in project(P, near):
            patch = image[int(round(v)) - 1:int(round(v)) + 2, int(round(u)) - 1:int(round(u)) + 2].astype(float)
            assert np.abs(patch - np.asarray(style.lines) * 255).max(axis=-1).min() < 40, (surface, u, v)


def test_qpos_moves_a_free_body_to_its_projected_pixel(tmp_path):
    spec = mujoco.MjSpec()
    add_court(spec, "indoor")
    body = spec.worldbody.add_body(name="box")
    body.add_freejoint()
    body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.3, 0.3, 0.3], rgba=[1, 0, 0, 1])
    model = spec.compile()
    cam = broadcast_camera()
    positions = np.array([[2.0, -5.0, 1.0], [-3.0, 6.0, 1.0]])
    qpos = np.tile(model.qpos0, (2, 1))
    qpos[:, :3] = positions
    config = RenderConfig(width=320, height=180, shadows=False)
    images = list(render_frames(model, FrameStates(qpos=qpos), [cam, cam], config))
    P = projection_matrix(cam, 320, 180)
    for image, expected in zip(images, project(P, positions)):
        red = (image[..., 0] > 150) & (image[..., 1] < 60) & (image[..., 2] < 60)
        rows, cols = np.nonzero(red)
        assert len(rows) > 4
        assert np.hypot(cols.mean() - expected[0], rows.mean() - expected[1]) < 1.5


def test_trail_draws_the_recent_path(hard_court):
    n = 12
    t = np.linspace(0.0, 1.0, n)
    ball = np.stack([np.zeros(n), -2.0 + 2.0 * t, 1.0 + 0.5 * t], axis=1)
    close = orbit_camera(target=tuple(ball[-1]), distance=4.0, azimuth_deg=0.0, elevation_deg=-10.0)
    cfg = RenderConfig(width=320, height=180, shadows=False, trail_length=10)
    with_trail = list(render_frames(hard_court, FrameStates(mocap_pos=ball[:, None], trail=ball), close, cfg))[-1]
    without = list(render_frames(hard_court, FrameStates(mocap_pos=ball[:, None]), close, cfg))[-1]
    changed = np.abs(with_trail.astype(int) - without.astype(int)).max(axis=-1) > 30
    cols = np.nonzero(changed)[1]
    assert changed.sum() > 20
    # the camera looks along +x, so image right is -y: the earlier positions (smaller y) lie right of the ball
    assert cols.min() > 150 and cols.max() > 230


def test_orbit_cameras_one_per_frame(hard_court, tmp_path):
    path = render_video(hard_court, FrameStates(), orbit_path(orbit_camera(distance=35.0), 4), tmp_path / "orbit.mp4", SMALL)
    _, frames = _decode(path)
    assert len(frames) == 4
    assert np.abs(frames[0].astype(int) - frames[1].astype(int)).mean() > 5  # a quarter turn apart


@pytest.mark.parametrize("states, config, name, message", [
    (FrameStates(), RenderConfig(width=161, height=90), "a.mp4", "even width"),
    (FrameStates(mocap_pos=np.zeros((3, 2, 3))), SMALL, "a.mp4", "mocap_pos must have shape"),
    (FrameStates(mocap_pos=np.full((3, 1, 3), np.nan)), SMALL, "a.mp4", "not finite at frame 0"),
    (FrameStates(mocap_pos=np.zeros((3, 1, 3)), trail=np.zeros((4, 3))), SMALL, "a.mp4", "same number of frames"),
    (FrameStates(), SMALL, "a.gif", "must end in .mp4"),
])
def test_bad_requests_are_user_errors_and_write_nothing(hard_court, tmp_path, states, config, name, message):
    with pytest.raises(UserError, match=message):
        render_video(hard_court, states, broadcast_camera(), tmp_path / name, config)
    assert list(tmp_path.iterdir()) == []


def test_a_render_failing_midway_leaves_no_file(hard_court, tmp_path, monkeypatch):
    real_render = render_module.SceneRenderer.render
    calls = []

    def failing(self, *args, **kwargs):
        calls.append(1)
        if len(calls) == 3:
            raise RuntimeError("GPU fell over")
        return real_render(self, *args, **kwargs)

    monkeypatch.setattr(render_module.SceneRenderer, "render", failing)
    with pytest.raises(RuntimeError):
        render_video(hard_court, FrameStates(mocap_pos=np.zeros((5, 1, 3))), broadcast_camera(), tmp_path / "x.mp4", SMALL)
    assert list(tmp_path.iterdir()) == []


def test_a_player_of_the_world_renders_where_projected():
    from tennislab.humanoid.builder import HumanoidConfig
    from tennislab.sim.world import WorldOptions, build_world

    world, _ = build_world([HumanoidConfig()], options=WorldOptions(surface="clay"))
    cam = broadcast_camera()
    config = RenderConfig(width=320, height=180, shadows=False)
    data = mujoco.MjData(world)
    mujoco.mj_kinematics(world, data)
    pelvis = data.xpos[world.body("near_Pelvis").id].copy()
    (with_player,) = render_frames(world, FrameStates(), cam, config)
    (empty,) = render_frames(court_model("clay"), FrameStates(), cam, config)
    rows, cols = np.nonzero(np.abs(with_player.astype(int) - empty.astype(int)).max(axis=-1) > 40)
    P = projection_matrix(cam, 320, 180)
    u, v = project(P, pelvis)
    feet_v = project(P, pelvis * [1, 1, 0])[1]
    assert cols.min() <= u <= cols.max() and rows.min() <= v <= rows.max()
    assert abs(rows.max() - feet_v) < 3           # standing on the ground
    assert 12 < rows.max() - rows.min() < 40      # ~1.8 m tall at this distance (projection: ~29 px)


def test_a_trail_longer_than_the_scene_holds_keeps_its_newest_points(marker_model):
    from tennislab.viz.render import SceneRenderer

    cam = orbit_camera(distance=10.0)
    with SceneRenderer(marker_model, 64, 36, shadows=False, extra_geoms=3) as renderer:
        renderer.render(cam, mocap_pos=np.zeros((1, 3)), trail=np.zeros((50, 3)))
        assert renderer.scene.ngeom == renderer.scene.maxgeom
