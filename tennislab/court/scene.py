"""The court as MuJoCo geometry: surface, lines, net, surround, boards and lights, for rendering.

Everything here is visual (contype = conaffinity = 0) except the ground plane at z = 0, which is
what players stand on and balls bounce on. The visual layers sit a few millimetres above the
plane (court 4 mm, lines 8 mm) so the depth buffer keeps them apart at broadcast distances.

Colours were measured on real broadcast frames (../shared/data/broadcast: Vienna for "hard",
Paris for "indoor", Rome for "clay"). The lights are set so that a horizontal surface renders
at exactly its colour (ambient + diffuse * cos(sun angle) = 1), which keeps renders comparable
with real frames pixel for pixel; vertical faces and shadows come out darker, as on TV.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from tennislab.court.geometry import (
    BASELINE_Y,
    DOUBLES_HALF_WIDTH,
    NET_HEIGHT_POST,
    NET_POST_X,
    RUNOFF_BEHIND,
    RUNOFF_SIDE,
    court_lines,
    net_height,
)
from tennislab.errors import UserError

RGB = tuple[float, float, float]

BALL_RADIUS = 0.0335             # ITF type-2 ball, 6.54-6.86 cm diameter
COURT_TOP_Z = 0.004              # top of the painted court layer above the ground plane
LINE_TOP_Z = 0.008               # top of the painted lines
LAYER_HALF_THICKNESS = 0.002
NET_BAND_HEIGHT = 0.06           # ITF: the white band is 5-6.35 cm deep each side
CENTRE_STRAP_WIDTH = 0.05
POST_RADIUS = 0.05
BOARD_HEIGHT = 1.0               # advertising boards at the edge of the run-off
# Baseline to back boards (9 m puts the far boards where the real frames show them, and the near
# ones just out of the broadcast view) and doubles sideline to side boards, on a show court; both
# above the ITF minimum run-off (RUNOFF_BEHIND, RUNOFF_SIDE).
BOARDS_BEHIND = max(RUNOFF_BEHIND, 9.0)
BOARDS_SIDE = max(RUNOFF_SIDE, 6.4)
ARENA_HALF_SIZE = (DOUBLES_HALF_WIDTH + BOARDS_SIDE, BASELINE_Y + BOARDS_BEHIND)
SUN_DIRECTION = (0.25, 0.35, -1.0)   # from above, slightly behind the near (camera) side
AMBIENT = 0.45                       # headlight ambient: the brightness of shadowed surfaces


@dataclasses.dataclass(frozen=True)
class SurfaceStyle:
    """Colours (linear 0-1 RGB as rendered) of one court preset."""

    court: RGB
    surround: RGB
    lines: RGB
    boards: RGB     # the advertising boards round the run-off
    stands: RGB     # the crowd beyond them: the skybox at the horizon
    speckle: float  # amplitude of the random texture on the surround (clay dust, worn grass)


def _rgb(r: int, g: int, b: int) -> RGB:
    return (r / 255.0, g / 255.0, b / 255.0)


SURFACES: dict[str, SurfaceStyle] = {
    # Vienna (Erste Bank Open): dark blue court, light blue surround.
    "hard": SurfaceStyle(_rgb(79, 111, 146), _rgb(118, 152, 184), _rgb(235, 238, 240), _rgb(12, 159, 246), _rgb(76, 15, 29), 0.0),
    # Paris (Rolex Paris Masters): teal court, grey surround, dark green boards.
    "indoor": SurfaceStyle(_rgb(90, 122, 114), _rgb(84, 84, 90), _rgb(235, 238, 240), _rgb(9, 35, 26), _rgb(23, 16, 18), 0.0),
    # Rome (Foro Italico): terracotta inside and out, off-white lines, dark boards.
    "clay": SurfaceStyle(_rgb(178, 95, 64), _rgb(170, 88, 55), _rgb(228, 214, 200), _rgb(22, 13, 14), _rgb(20, 19, 27), 0.08),
    # Grass (no clip here; typical grass-court broadcast colours).
    "grass": SurfaceStyle(_rgb(96, 142, 62), _rgb(86, 128, 56), _rgb(238, 240, 236), _rgb(20, 62, 36), _rgb(30, 34, 30), 0.08),
}


def surface_style(surface: str) -> SurfaceStyle:
    try:
        return SURFACES[surface]
    except KeyError:
        raise UserError(f"unknown court surface '{surface}' (choose from {', '.join(SURFACES)})") from None


def add_court(spec: mujoco.MjSpec, surface: str = "hard") -> None:
    """Add the ground plane, court, lines, net, boards, a dark arena skybox and lights to `spec`.

    Names are prefixed "court_" except the collidable plane, "ground". Also sets the headlight
    (ambient only) and a sun with shadows; see the module docstring for why.
    """
    style = surface_style(surface)
    world = spec.worldbody
    _add_lights(spec)
    _add_skybox(spec, style)

    # A plane collides everywhere; its size only limits what is drawn (the arena floor).
    ground_mat = _speckled_material(spec, "court_ground", style.surround, style.speckle, repeat=ARENA_HALF_SIZE[1] / 2)
    world.add_geom(
        name="ground", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[*ARENA_HALF_SIZE, 1.0],
        material=ground_mat, condim=3,
    )
    court_mat = _speckled_material(spec, "court_surface", style.court, style.speckle / 2, repeat=6.0)
    _visual_box(world, "court_surface", [0, 0, COURT_TOP_Z - LAYER_HALF_THICKNESS],
                [DOUBLES_HALF_WIDTH, BASELINE_Y, LAYER_HALF_THICKNESS], style.court, material=court_mat)
    _add_lines(world, style)
    _add_net(spec)
    _add_boards(spec, style)


def add_ball_marker(spec: mujoco.MjSpec, name: str = "ball", radius: float = BALL_RADIUS,
                    rgba: tuple[float, float, float, float] = (0.85, 0.95, 0.15, 1.0)) -> mujoco.MjsBody:
    """A mocap body with a visual ball: placed each frame through data.mocap_pos, never simulated.

    Trails are drawn by the renderer (tennislab.viz.render), so they cost no model state.
    """
    body = spec.worldbody.add_body(name=name, mocap=True, pos=[0, 0, radius])
    body.add_geom(name=f"{name}_geom", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[radius, 0, 0],
                  rgba=list(rgba), contype=0, conaffinity=0)
    return body


def _sun() -> tuple[np.ndarray, float]:
    """The sun's unit direction and its diffuse strength: ambient + diffuse * cos = 1 on the ground."""
    sun = np.asarray(SUN_DIRECTION) / np.linalg.norm(SUN_DIRECTION)
    return sun, (1.0 - AMBIENT) / -sun[2]


def _brightness(normal: tuple[float, float, float]) -> float:
    """How bright a surface facing `normal` renders, relative to the ground."""
    sun, diffuse = _sun()
    return AMBIENT + diffuse * max(0.0, -float(np.dot(sun, normal)))


def _add_lights(spec: mujoco.MjSpec) -> None:
    sun, diffuse = _sun()
    spec.visual.headlight.ambient = [AMBIENT] * 3
    spec.visual.headlight.diffuse = [0.0] * 3
    spec.visual.headlight.specular = [0.0] * 3
    spec.visual.quality.shadowsize = 2048   # 8192 renders 6x slower in software (llvmpipe)
    spec.worldbody.add_light(
        name="court_sun", type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, pos=[0, 0, 40], dir=list(sun),
        diffuse=[diffuse] * 3, specular=[0.15] * 3, ambient=[0, 0, 0], castshadow=True,
    )


def _add_skybox(spec: mujoco.MjSpec, style: SurfaceStyle) -> None:
    """A dark arena all round, darker overhead. (A speckled "crowd" texture turned into blocks at
    broadcast zoom, where one texel of a 512 px skybox face covers about 10 px.)"""
    stands = np.asarray(style.stands)
    spec.add_texture(
        name="court_sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX, builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
        rgb1=list(stands * 0.4), rgb2=list(stands), width=256, height=256,
    )


def _speckled_material(spec: mujoco.MjSpec, name: str, rgb: RGB, speckle: float, repeat: float) -> str:
    """A matte material of colour `rgb`, with random darker grains when speckle > 0."""
    mat = spec.add_material(name=name, specular=0.0, shininess=0.0, reflectance=0.0, rgba=[*rgb, 1.0])
    if speckle > 0:
        spec.add_texture(
            name=name, type=mujoco.mjtTexture.mjTEXTURE_2D, builtin=mujoco.mjtBuiltin.mjBUILTIN_FLAT,
            mark=mujoco.mjtMark.mjMARK_RANDOM, random=0.15, width=512, height=512,
            rgb1=[1.0, 1.0, 1.0], rgb2=[1.0, 1.0, 1.0], markrgb=[1.0 - speckle] * 3,
        )
        mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = name
        mat.texrepeat = [repeat, repeat]
    return name


def _visual_box(body: mujoco.MjsBody, name: str, pos, half_size, rgb: RGB, alpha: float = 1.0,
                material: str = "", quat=(1.0, 0.0, 0.0, 0.0)) -> None:
    # a geom's own rgba would override its material's colour, so set one or the other
    colour = {"material": material} if material else {"rgba": [*rgb, alpha]}
    body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_BOX, pos=list(pos), size=list(half_size), quat=list(quat),
                  contype=0, conaffinity=0, group=1, **colour)


def _add_lines(world: mujoco.MjsBody, style: SurfaceStyle) -> None:
    z = (COURT_TOP_Z + LINE_TOP_Z) / 2
    for line in court_lines():
        start, end = np.asarray(line.start), np.asarray(line.end)
        delta = end - start
        yaw = np.arctan2(delta[1], delta[0])
        centre = (start + end) / 2
        _visual_box(world, f"court_line_{line.name}", [centre[0], centre[1], z],
                    [np.linalg.norm(delta) / 2, line.width / 2, (LINE_TOP_Z - COURT_TOP_Z) / 2], style.lines,
                    quat=(np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)))


def _slab_mesh(x: np.ndarray, z_bottom: np.ndarray, z_top: np.ndarray, half_thickness: float) -> tuple[np.ndarray, np.ndarray]:
    """A closed thin slab in the plane y = 0 between z_bottom(x) and z_top(x): vertices and faces.

    Four vertices per sample (front-bottom, front-top, back-top, back-bottom); faces wind
    counter-clockwise seen from outside, so MuJoCo computes a positive volume.
    """
    n = len(x)
    t = half_thickness
    ring = np.stack([
        np.stack([x, np.full(n, -t), z_bottom], 1),
        np.stack([x, np.full(n, -t), z_top], 1),
        np.stack([x, np.full(n, t), z_top], 1),
        np.stack([x, np.full(n, t), z_bottom], 1),
    ], 1)  # (n, 4, 3)
    verts = ring.reshape(-1, 3)
    faces = []
    for i in range(n - 1):
        a, b = 4 * i, 4 * (i + 1)
        for k in range(4):
            k2 = (k + 1) % 4
            faces += [(a + k, b + k, b + k2), (a + k, b + k2, a + k2)]
    last = 4 * (n - 1)
    faces += [(0, 2, 1), (0, 3, 2), (last, last + 1, last + 2), (last, last + 2, last + 3)]
    return verts, np.asarray(faces, dtype=np.int32)


def _add_mesh_geom(spec: mujoco.MjSpec, name: str, verts: np.ndarray, faces: np.ndarray, rgba) -> None:
    spec.add_mesh(name=name, uservert=verts.ravel().tolist(), userface=faces.ravel().tolist())
    spec.worldbody.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=name, rgba=list(rgba),
                            contype=0, conaffinity=0, group=1)


def _add_net(spec: mujoco.MjSpec) -> None:
    """Net with its sagging cord (net_height), the white band, the centre strap and the posts."""
    x = np.linspace(-NET_POST_X, NET_POST_X, 65)
    cord = net_height(x)
    verts, faces = _slab_mesh(x, np.zeros_like(x), cord - NET_BAND_HEIGHT, 0.004)
    # alpha per face: the slab has two, and the real net darkens the court behind it by ~17%
    _add_mesh_geom(spec, "court_net", verts, faces, (0.02, 0.02, 0.02, 0.09))
    verts, faces = _slab_mesh(x, cord - NET_BAND_HEIGHT, cord, 0.012)
    _add_mesh_geom(spec, "court_net_band", verts, faces, (0.95, 0.95, 0.95, 1.0))
    strap_top = float(net_height(0.0)) - NET_BAND_HEIGHT
    _visual_box(spec.worldbody, "court_net_strap", [0, 0, strap_top / 2],
                [CENTRE_STRAP_WIDTH / 2, 0.008, strap_top / 2], (0.95, 0.95, 0.95))
    for sx, tag in ((-1, "left"), (1, "right")):
        spec.worldbody.add_geom(
            name=f"court_net_post_{tag}", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            pos=[sx * (NET_POST_X + POST_RADIUS), 0, (NET_HEIGHT_POST + 0.03) / 2],
            size=[POST_RADIUS, (NET_HEIGHT_POST + 0.03) / 2, 0], rgba=[0.12, 0.16, 0.14, 1.0],
            contype=0, conaffinity=0, group=1,
        )


def _add_boards(spec: mujoco.MjSpec, style: SurfaceStyle) -> None:
    """Advertising boards around the run-off; the crowd beyond them is the skybox.

    The boards are lit (LED) panels: they emit what the sun does not give the far boards' face,
    so that face renders at the colour measured on real frames.
    """
    spec.add_material(name="court_boards", rgba=[*style.boards, 1.0], specular=0.0, shininess=0.0,
                      emission=1.0 - _brightness((0.0, -1.0, 0.0)))
    x_edge, y_edge = ARENA_HALF_SIZE
    half_h = BOARD_HEIGHT / 2
    world = spec.worldbody
    for sy, tag in ((1, "far"), (-1, "near")):
        _visual_box(world, f"court_board_{tag}", [0, sy * (y_edge + 0.1), half_h], [x_edge + 0.2, 0.1, half_h],
                    style.boards, material="court_boards")
    for sx, tag in ((-1, "left"), (1, "right")):
        _visual_box(world, f"court_board_{tag}", [sx * (x_edge + 0.1), 0, half_h], [0.1, y_edge + 0.2, half_h],
                    style.boards, material="court_boards")


def court_model(surface: str = "hard", ball: bool = True) -> mujoco.MjModel:
    """A compiled model of the empty court (plus the mocap ball): for renders without players."""
    spec = mujoco.MjSpec()
    spec.modelname = f"court_{surface}"
    add_court(spec, surface)
    if ball:
        add_ball_marker(spec)
    return spec.compile()
