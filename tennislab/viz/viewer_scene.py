"""What the browser viewer shows, computed without a browser: geometry, poses, trail, texts, views.

The viewer draws the very MuJoCo model the simulation and the MP4 renders use (court, players,
rackets), so what one sees in the browser is what was simulated. Every geom becomes one mesh in
its own frame (`geom_mesh`); the court's geoms never move, the players' are posed per frame from
`GeomPoses`, computed for the whole record up front so scrubbing costs no kinematics.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import torch
import trimesh

from tennislab.errors import UserError
from tennislab.eval.record import MatchRecord, ShotTable
from tennislab.eval.render import record_qpos
from tennislab.kinematics.rotations import matrix_to_quat
from tennislab.sim.world import BALL_MARKER, WorldOptions, build_world
from tennislab.viz.cameras import camera_preset

# The four fixed views of the viewer, all from tennislab.viz.cameras.
VIEW_NAMES = ("broadcast", "side", "high", "far")
UNBOUNDED_PLANE_HALF_SIZE = 100.0  # what a plane of size 0 (infinite) is drawn as
_DEFAULT_GEOM_RGBA = (0.5, 0.5, 0.5, 1.0)  # MuJoCo's: a geom left at it takes its material's colour


@dataclasses.dataclass(frozen=True)
class GeomVisual:
    """One geom as a mesh in the geom's own frame, with its colour."""

    geom_id: int
    name: str
    vertices: np.ndarray  # (V, 3) float32
    faces: np.ndarray     # (F, 3) uint32
    rgb: tuple[int, int, int]
    opacity: float


@dataclasses.dataclass(frozen=True)
class GeomPoses:
    """World poses of the moving geoms at every frame of a record."""

    geom_ids: np.ndarray  # (G,)
    pos: np.ndarray       # (T, G, 3) float32
    quat: np.ndarray      # (T, G, 4) float32, wxyz


@dataclasses.dataclass(frozen=True)
class View:
    """A camera as the browser's camera takes it: eye, look-at point, vertical fov in radians."""

    position: tuple[float, float, float]
    look_at: tuple[float, float, float]
    fov_rad: float


def geom_mesh(model: mujoco.MjModel, geom_id: int) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3), faces (F, 3)) of geom `geom_id` in its own frame, as MuJoCo sizes it."""
    kind = mujoco.mjtGeom(model.geom_type[geom_id])
    size = model.geom_size[geom_id]
    if kind == mujoco.mjtGeom.mjGEOM_BOX:
        mesh = trimesh.creation.box(extents=2.0 * size)
    elif kind == mujoco.mjtGeom.mjGEOM_SPHERE:
        mesh = trimesh.creation.icosphere(subdivisions=2, radius=size[0])
    elif kind == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
        mesh = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
        mesh.apply_scale(size)
    elif kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
        mesh = trimesh.creation.capsule(height=2.0 * size[1], radius=size[0], count=[12, 12])
    elif kind == mujoco.mjtGeom.mjGEOM_CYLINDER:
        mesh = trimesh.creation.cylinder(radius=size[0], height=2.0 * size[1], sections=24)
    elif kind == mujoco.mjtGeom.mjGEOM_PLANE:
        hx, hy = (s if s > 0 else UNBOUNDED_PLANE_HALF_SIZE for s in size[:2])
        verts = np.array([[-hx, -hy, 0.0], [hx, -hy, 0.0], [hx, hy, 0.0], [-hx, hy, 0.0]])
        return verts.astype(np.float32), np.array([[0, 1, 2], [0, 2, 3]], dtype=np.uint32)
    elif kind == mujoco.mjtGeom.mjGEOM_MESH:
        mesh_id = model.geom_dataid[geom_id]
        v0, nv = model.mesh_vertadr[mesh_id], model.mesh_vertnum[mesh_id]
        f0, nf = model.mesh_faceadr[mesh_id], model.mesh_facenum[mesh_id]
        return model.mesh_vert[v0 : v0 + nv].astype(np.float32), model.mesh_face[f0 : f0 + nf].astype(np.uint32)
    else:
        raise UserError(f"the viewer cannot draw geom type {kind.name} (geom {geom_id})")
    return np.asarray(mesh.vertices, dtype=np.float32), np.asarray(mesh.faces, dtype=np.uint32)


def geom_rgba(model: mujoco.MjModel, geom_id: int) -> np.ndarray:
    """The colour MuJoCo draws a geom in: its own rgba, or its material's when left at the default."""
    mat = model.geom_matid[geom_id]
    if mat >= 0 and np.allclose(model.geom_rgba[geom_id], _DEFAULT_GEOM_RGBA):
        return model.mat_rgba[mat].copy()
    return model.geom_rgba[geom_id].copy()


def geom_visual(model: mujoco.MjModel, geom_id: int) -> GeomVisual:
    verts, faces = geom_mesh(model, geom_id)
    rgba = geom_rgba(model, geom_id)
    name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, geom_id) or f"geom{geom_id}"
    rgb = tuple(int(round(c * 255)) for c in np.clip(rgba[:3], 0.0, 1.0))
    return GeomVisual(geom_id, name, verts, faces, rgb, float(rgba[3]))  # type: ignore[arg-type]


def split_geoms(model: mujoco.MjModel) -> tuple[list[int], list[int]]:
    """(static, moving) ids of the visible geoms; the ball marker is left out (the viewer draws
    the record's ball itself, hidden where it is NaN)."""
    ball_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, BALL_MARKER)
    static, moving = [], []
    for g in range(model.ngeom):
        body = model.geom_bodyid[g]
        if body == ball_body or geom_rgba(model, g)[3] <= 0.0 or model.geom_group[g] > 2:
            continue
        (static if body == 0 else moving).append(g)
    return static, moving


def record_world(record: MatchRecord) -> tuple[mujoco.MjModel, np.ndarray]:
    """The record's court and players as a compiled model, and its qpos at every frame (T, nq)."""
    model, layouts = build_world([p.humanoid_config() for p in record.players],
                                 options=WorldOptions(surface=record.surface))
    return model, record_qpos(record, model, layouts)


def geom_poses(model: mujoco.MjModel, qpos: np.ndarray, geom_ids: list[int]) -> GeomPoses:
    """World pose of `geom_ids` at every row of qpos (T, nq): forward kinematics per frame (tens of
    microseconds each, so minutes of record take seconds), then one batched matrix-to-quaternion
    conversion."""
    data = mujoco.MjData(model)
    ids = np.asarray(geom_ids, dtype=int)
    pos = np.empty((len(qpos), len(ids), 3))
    mats = np.empty((len(qpos), len(ids), 9))
    for t, q in enumerate(qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        pos[t], mats[t] = data.geom_xpos[ids], data.geom_xmat[ids]
    quat = matrix_to_quat(torch.from_numpy(mats.reshape(len(qpos), len(ids), 3, 3))).numpy()
    return GeomPoses(ids, pos.astype(np.float32), quat.astype(np.float32))


def trail(ball_pos: np.ndarray, frame: int, length: int) -> tuple[np.ndarray, np.ndarray]:
    """The ball's last `length` positions before `frame`, oldest first, (length, 3), and their
    opacities (length,): fading in toward the ball, 0 where there was no ball (or no frame yet)."""
    idx = frame - length + np.arange(length)
    pos = ball_pos[np.clip(idx, 0, len(ball_pos) - 1)]
    shown = (idx >= 0) & np.isfinite(pos).all(axis=1)
    opacity = np.where(shown, np.linspace(0.1, 0.7, length), 0.0)
    return np.where(shown[:, None], pos, 0.0), opacity


def spin_text(rps: float) -> str:
    if not np.isfinite(rps):
        return "spin unknown"
    if abs(rps) < 0.05:
        return "no spin"
    return f"{'topspin' if rps > 0 else 'backspin'} {abs(rps):.1f} rev/s"


def _xy(p: np.ndarray) -> str:
    return f"({p[0]:.2f}, {p[1]:.2f})"


def _speed(v: float) -> str:
    return f"{v:.1f} m/s" if np.isfinite(v) else "? m/s"


def shot_frame(shots: ShotTable, i: int) -> int:
    """The frame to show for shot i: its contact, or its launch when it was missed."""
    hit = int(shots["hit_frame"][i])
    return hit if hit >= 0 else max(0, int(shots["launch_frame"][i]))


def shot_label(shots: ShotTable, i: int, fps: float) -> str:
    """One line for the shot list: number, time, hitter, stroke and outcome."""
    stroke = str(shots["stroke"][i]) or "missed"
    if not shots["hit"][i]:
        outcome = "missed"
    elif shots["bounce_in"][i]:
        outcome = f"in, {shots['bounce_error'][i]:.2f} m off"
    else:
        outcome = "out"
    t = shot_frame(shots, i) / fps
    return f"#{i + 1} {int(t // 60)}:{t % 60:04.1f} P{int(shots['hitter'][i])} {stroke}: {outcome}"


def shot_details(shots: ShotTable, i: int, player_names: list[str]) -> str:
    """Markdown of everything the shot table says about shot i."""
    hitter = int(shots["hitter"][i])
    who = player_names[hitter] if 0 <= hitter < len(player_names) else "?"
    target = shots["target"][i]
    asked = "topspin" if shots["target_topspin"][i] else "backspin"
    lines = [
        f"**Shot {i + 1}** (session {int(shots['session'][i])}, player {hitter} '{who}')",
        f"- incoming: {_speed(shots['incoming_speed'][i])}, {spin_text(shots['incoming_spin_rps'][i])}",
        f"- asked: {asked} to {_xy(target)}" if np.isfinite(target).all() else "- asked: no target",
    ]
    if not shots["hit"][i]:
        lines.append("- missed: no racket contact")
        return "\n".join(lines)
    bounce = shots["bounce"][i]
    lines += [
        f"- stroke: {shots['stroke'][i] or '?'}",
        f"- outgoing: {_speed(shots['out_speed'][i])}, {spin_text(shots['out_spin_rps'][i])}",
    ]
    if not np.isfinite(bounce).all():
        lines.append("- bounce: none (net or no landing)")
    elif shots["bounce_in"][i]:
        lines.append(f"- bounce: {_xy(bounce)} **in**, {shots['bounce_error'][i]:.2f} m from the target")
    else:
        miss = f", {np.linalg.norm(bounce - target):.2f} m from the target" if np.isfinite(target).all() else ""
        lines.append(f"- bounce: {_xy(bounce)} **out**{miss}")
    return "\n".join(lines)


def view(name: str) -> View:
    """A camera preset of tennislab.viz.cameras as the browser takes it."""
    cam = camera_preset(name)
    return View(tuple(map(float, cam.position)), tuple(map(float, cam.target)), float(np.radians(cam.fovy_deg)))
