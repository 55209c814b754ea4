"""BVH (Biovision hierarchy) import and export, so clips open in Blender and mocap comes in.

Export writes our 24-joint skeleton (joint names as in tennislab.humanoid.skeleton), in metres,
in the usual BVH axes: y up, the character facing +z (so its right hand points to -x), with
"Zrotation Xrotation Yrotation" channels. Importing such a file restores the clip exactly (and the
body shape's proportions from the offsets; mass and girth are not in BVH). Any other BVH (any
joint names, channel orders, units, rest pose) is retargeted onto our skeleton by joint names
(Mixamo, CMU and SMPL-style names are recognised) and the spine path between hips and neck;
position channels below the root are ignored there (our bone lengths rule).
"""

from __future__ import annotations

import dataclasses
import re
import warnings
from pathlib import Path
from typing import Optional

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from tennislab.errors import UserError
from tennislab.humanoid.skeleton import JOINT_NAMES, NUM_JOINTS, PARENTS, BodyShape, body_scale, joint_offsets
from tennislab.io import write_text
from tennislab.motion.clip import MotionClip
from tennislab.motion.retarget import SourceSkeleton, resample, retarget, tree_forward_kinematics

# Vectors in BVH axes (x left of a character facing +z, y up) -> ours (x right, y forward, z up).
BVH_TO_OURS = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])
EXPORT_ORDER = "ZXY"
# End-site offsets (our axes, metres at 1.75 m) for the leaves, so viewers can draw the last bones.
_END_SITES = {"Head": (0.0, 0.0, 0.145), "L_Toe": (0.0, 0.05, 0.0), "R_Toe": (0.0, 0.05, 0.0),
              "L_Hand": (-0.08, 0.0, 0.0), "R_Hand": (0.08, 0.0, 0.0)}
_POSITION_CHANNELS = ("Xposition", "Yposition", "Zposition")
_ROTATION_CHANNELS = ("Xrotation", "Yrotation", "Zrotation")


@dataclasses.dataclass
class BvhFile:
    """A parsed BVH file, in its own axes and units."""

    names: list[str]
    parents: list[int]
    offsets: np.ndarray
    """(J, 3)"""
    channels: list[list[str]]
    frame_time: float
    motion: np.ndarray
    """(F, total channels)"""
    end_sites: dict[int, np.ndarray] = dataclasses.field(default_factory=dict)
    """joint index -> offset of its End Site"""

    def channel_columns(self) -> list[slice]:
        starts = np.cumsum([0] + [len(c) for c in self.channels])
        return [slice(int(a), int(b)) for a, b in zip(starts[:-1], starts[1:])]

    def local_rotations(self) -> np.ndarray:
        """(F, J, 4) local rotations (w, x, y, z) in the file's axes; each joint's rotation channels
        compose in their listed order (R = R_first R_second R_third), as the format defines."""
        out = np.zeros((len(self.motion), len(self.names), 4))
        out[..., 0] = 1.0
        for j, (cols, chans) in enumerate(zip(self.channel_columns(), self.channels)):
            rot = [(k, c[0]) for k, c in enumerate(chans) if c in _ROTATION_CHANNELS]
            if not rot:
                continue
            angles = self.motion[:, cols][:, [k for k, _ in rot]]
            xyzw = Rotation.from_euler("".join(a for _, a in rot), angles, degrees=True).as_quat()
            out[:, j] = xyzw[:, [3, 0, 1, 2]]
        return out

    def frame_offsets(self) -> np.ndarray:
        """(F, J, 3) each joint's offset from its parent per frame, in the file's axes: the rest
        offset, with any position channels taking its place (for the root: its translation)."""
        out = np.tile(self.offsets, (len(self.motion), 1, 1))
        for j, (cols, chans) in enumerate(zip(self.channel_columns(), self.channels)):
            for axis, name in enumerate(_POSITION_CHANNELS):
                if name in chans:
                    out[:, j, axis] = self.motion[:, cols][:, chans.index(name)]
        return out


def parse_bvh(text: str, origin: str = "BVH") -> BvhFile:
    """Parse BVH text, with a UserError naming the problem for malformed input."""
    tokens = text.split()
    pos = 0

    def take(expected: Optional[str] = None) -> str:
        nonlocal pos
        if pos >= len(tokens):
            raise UserError(f"{origin}: unexpected end of file" + (f" (expected {expected!r})" if expected else ""))
        tok = tokens[pos]
        pos += 1
        if expected is not None and tok.upper() != expected.upper():
            raise UserError(f"{origin}: expected {expected!r}, found {tok!r}")
        return tok

    def number() -> float:
        tok = take()
        try:
            return float(tok)
        except ValueError:
            raise UserError(f"{origin}: expected a number, found {tok!r}") from None

    names, parents, offsets, channels, end_sites = [], [], [], [], {}
    take("HIERARCHY")
    take("ROOT")
    stack: list[int] = []
    name = take()
    while True:
        names.append(name)
        parents.append(stack[-1] if stack else -1)
        stack.append(len(names) - 1)
        take("{")
        take("OFFSET")
        offsets.append([number() for _ in range(3)])
        take("CHANNELS")
        count = int(number())
        chans = [take() for _ in range(count)]
        unknown = [c for c in chans if c not in _POSITION_CHANNELS + _ROTATION_CHANNELS]
        if unknown:
            raise UserError(f"{origin}: joint {name!r} has unknown channels {unknown}")
        channels.append(chans)
        # Children, end sites and closing braces until the next JOINT or the end of the hierarchy.
        while True:
            tok = take()
            if tok.upper() == "JOINT":
                name = take()
                break
            if tok.upper() == "END":
                take("Site")
                take("{")
                take("OFFSET")
                end_sites[stack[-1]] = np.array([number() for _ in range(3)])
                take("}")
            elif tok == "}":
                stack.pop()
                if not stack:
                    break
            else:
                raise UserError(f"{origin}: unexpected {tok!r} in the hierarchy")
        if not stack:
            break
    take("MOTION")
    take("Frames:")
    frames = int(number())
    take("Frame")
    take("Time:")
    frame_time = number()
    width = sum(len(c) for c in channels)
    values = tokens[pos:]
    if frames < 1 or frame_time <= 0:
        raise UserError(f"{origin}: needs at least one frame and a positive frame time")
    if len(values) != frames * width:
        raise UserError(f"{origin}: expected {frames} frames of {width} values, found {len(values)} values")
    try:
        motion = np.array(values, dtype=np.float64).reshape(frames, width)
    except ValueError:
        raise UserError(f"{origin}: the motion block holds non-numbers") from None
    if not np.isfinite(motion).all():
        raise UserError(f"{origin}: the motion block holds non-finite values")
    return BvhFile(names, parents, np.array(offsets, dtype=np.float64), channels, frame_time, motion, end_sites)


def _to_our_axes(q: np.ndarray) -> np.ndarray:
    return np.concatenate([q[..., :1], q[..., 1:] @ BVH_TO_OURS.T], axis=-1)


def _to_bvh_axes(q: np.ndarray) -> np.ndarray:
    return np.concatenate([q[..., :1], q[..., 1:] @ BVH_TO_OURS], axis=-1)


def _fmt(values: np.ndarray) -> str:
    return " ".join(f"{v:.10g}" for v in values)


def format_bvh(bvh: BvhFile) -> str:
    """BVH text of a BvhFile, whose joints must be in depth-first order (as parse_bvh gives them)."""
    if _depth_first(bvh.parents) != list(range(len(bvh.names))):
        raise ValueError("BvhFile joints must be listed depth first")
    children = {j: [c for c, p in enumerate(bvh.parents) if p == j] for j in range(len(bvh.names))}
    lines = ["HIERARCHY"]

    def write(j: int, depth: int) -> None:
        pad = "  " * depth
        lines.extend([f"{pad}{'ROOT' if j == 0 else 'JOINT'} {bvh.names[j]}", f"{pad}{{", f"{pad}  OFFSET {_fmt(bvh.offsets[j])}"])
        lines.append(f"{pad}  CHANNELS {len(bvh.channels[j])} {' '.join(bvh.channels[j])}")
        for c in children[j]:
            write(c, depth + 1)
        if j in bvh.end_sites:
            lines.extend([f"{pad}  End Site", f"{pad}  {{", f"{pad}    OFFSET {_fmt(bvh.end_sites[j])}", f"{pad}  }}"])
        lines.append(f"{pad}}}")

    write(0, 0)
    lines += ["MOTION", f"Frames: {len(bvh.motion)}", f"Frame Time: {bvh.frame_time:.10g}"]
    lines += [_fmt(row) for row in bvh.motion]
    return "\n".join(lines) + "\n"


def _depth_first(parents: list[int] | tuple[int, ...]) -> list[int]:
    """Joint indices in the order a BVH hierarchy lists them (children in index order)."""
    order, stack = [], [0]
    while stack:
        j = stack.pop()
        order.append(j)
        stack.extend(reversed([c for c, p in enumerate(parents) if p == j]))
    return order


def clip_to_bvh(clip: MotionClip, order: str = EXPORT_ORDER) -> BvhFile:
    """Our skeleton playing `clip`, in BVH axes and metres, rotation channels in `order` (e.g. "ZXY").
    Joints are listed depth first, as the hierarchy and the motion columns must be. BVH has no
    validity mask: invalid frames hold the last valid pose."""
    clip.validate()
    clip = clip.held_invalid()
    listed = _depth_first(PARENTS)
    rot_channels = [f"{axis}rotation" for axis in order]
    channels = [list(_POSITION_CHANNELS) + rot_channels] + [rot_channels] * (NUM_JOINTS - 1)
    end_scale = body_scale(clip.shape) / body_scale(BodyShape(height_m=1.75))
    end_sites = {listed.index(JOINT_NAMES.index(n)): np.array(v) * end_scale @ BVH_TO_OURS for n, v in _END_SITES.items()}
    quat_xyzw = _to_bvh_axes(clip.rotations[:, listed]).reshape(-1, 4)[:, [1, 2, 3, 0]]
    with warnings.catch_warnings():  # at gimbal lock scipy picks one of the equivalent angle sets: still exact
        warnings.filterwarnings("ignore", message="Gimbal lock detected")
        angles = Rotation.from_quat(quat_xyzw).as_euler(order, degrees=True).reshape(clip.num_frames, NUM_JOINTS * 3)
    motion = np.concatenate([clip.root_pos @ BVH_TO_OURS, angles], axis=1)
    names = [JOINT_NAMES[j] for j in listed]
    parents = [-1] + [listed.index(PARENTS[j]) for j in listed[1:]]
    offsets = joint_offsets(clip.shape)[listed] @ BVH_TO_OURS
    return BvhFile(names, parents, offsets, channels, 1.0 / clip.fps, motion, end_sites)


def export_bvh(path: str | Path, clip: MotionClip) -> None:
    """Write `clip` to a .bvh file atomically."""
    write_text(path, format_bvh(clip_to_bvh(clip)))


def _own_order(bvh: BvhFile) -> Optional[list[int]]:
    """File joint index of each of our joints, if the file holds our tree (names and parents)."""
    if sorted(bvh.names) != sorted(JOINT_NAMES):
        return None
    order = [bvh.names.index(n) for n in JOINT_NAMES]
    for j in range(1, NUM_JOINTS):
        if bvh.names[bvh.parents[order[j]]] != JOINT_NAMES[PARENTS[j]]:
            return None
    return order


def _own_shape(offsets: np.ndarray) -> Optional[BodyShape]:
    """The body shape with these (24, 3) offsets (our axes and joint order), if there is one."""
    ref = joint_offsets(BodyShape())
    idx = {n: i for i, n in enumerate(JOINT_NAMES)}

    def ratio(name: str, axis: int) -> float:
        return float(offsets[idx[name], axis] / ref[idx[name], axis])

    s = ratio("Head", 2)  # uniform part of the scale: Head is scaled by no group factor
    factors = {
        "leg_scale": ratio("L_Ankle", 2) / s,
        "arm_scale": ratio("L_Elbow", 0) / s,
        "torso_scale": ratio("Neck", 2) / s,
        "hip_width_scale": ratio("L_Hip", 0) / s,
        "shoulder_width_scale": ratio("L_Shoulder", 0) / s,
    }
    unit = BodyShape(height_m=1.0, **factors)
    shape = dataclasses.replace(unit, height_m=s * body_scale(BodyShape()) / body_scale(unit))
    if not np.allclose(joint_offsets(shape), offsets, atol=1e-7):
        return None
    return shape


def _normal(name: str) -> str:
    return re.sub(r"[^a-z0-9]", "", name.lower().replace("mixamorig", ""))


_LIMB_ALIASES = {
    "Hip": ("upleg", "upperleg", "thigh", "hip"),
    "Knee": ("leg", "lowerleg", "shin", "knee", "calf"),
    "Ankle": ("foot", "ankle"),
    "Toe": ("toebase", "toe", "toes"),
    "Shoulder": ("arm", "upperarm", "shldr", "shoulder"),
    "Thorax": ("shoulder", "collar", "clavicle", "thorax"),
    "Elbow": ("forearm", "lowerarm", "elbow"),
    "Wrist": ("wrist", "hand"),
    "Hand": ("handindex1", "handmiddle1", "fingers", "finger", "hand"),
}


def guess_joint_map(names: list[str], parents: list[int]) -> dict[str, str]:
    """Our joint name -> the source joint name, from common naming schemes and the spine path."""
    normal = {_normal(n): n for n in names}
    found: dict[str, str] = {}
    used: set[str] = set()
    for side, prefixes in (("L", ("left", "l")), ("R", ("right", "r"))):
        for part, aliases in _LIMB_ALIASES.items():
            for alias in aliases:
                hit = next((normal[p + alias] for p in prefixes if p + alias in normal and normal[p + alias] not in used), None)
                if hit:
                    found[f"{side}_{part}"] = hit
                    used.add(hit)
                    break
    for ours, aliases in (("Pelvis", ("hips", "pelvis", "hip", "root")), ("Neck", ("neck", "neck1")), ("Head", ("head",))):
        hit = next((normal[a] for a in aliases if a in normal), None)
        if hit:
            found[ours] = hit
    if "Pelvis" not in found:
        found["Pelvis"] = names[0]
    if "Neck" in found:
        # The source joints strictly between the pelvis and the neck become Torso / Spine / Chest.
        chain, j = [], parents[names.index(found["Neck"])]
        while j > 0 and names[j] != found["Pelvis"]:
            chain.append(names[j])
            j = parents[j]
        chain.reverse()
        if len(chain) == 1:
            found["Chest"] = chain[0]
        elif len(chain) == 2:
            found["Torso"], found["Chest"] = chain
        elif chain:
            found["Torso"], found["Spine"], found["Chest"] = chain[0], chain[len(chain) // 2], chain[-1]
    return found


def import_bvh(
    path: str | Path,
    shape: Optional[BodyShape] = None,
    fps: Optional[float] = None,
    start_xy: Optional[tuple[float, float]] = None,
) -> MotionClip:
    """A clip from a BVH file: our own export comes back exactly (and in place); anything else is
    retargeted onto `shape` (default BodyShape()), grounded, and moved to start at `start_xy` if
    given. `fps` defaults to the file's frame rate."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"BVH file not found: {path}")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as err:
        raise UserError(f"cannot read {path} ({err})") from None
    bvh = parse_bvh(text, origin=str(path))
    rotations = _to_our_axes(bvh.local_rotations())
    offsets = bvh.frame_offsets() @ BVH_TO_OURS.T
    meta = {"name": path.stem, "origin": str(path)}
    order = _own_order(bvh)
    own = None if order is None else _own_shape(bvh.offsets[order] @ BVH_TO_OURS.T)
    if own is not None and shape is None:
        root, rotations, fps = _resampled(offsets[:, 0], rotations[:, order], bvh.frame_time, fps)
        return MotionClip(fps=fps, root_pos=root, rotations=rotations, shape=own, source="mocap", meta=meta)
    joint_map = guess_joint_map(bvh.names, bvh.parents)
    missing = [j for j in ("L_Hip", "R_Hip", "L_Knee", "R_Knee", "L_Ankle", "R_Ankle") if j not in joint_map]
    if missing:
        raise UserError(f"{path}: could not find the joints for {', '.join(missing)} among {', '.join(bvh.names)}")
    skeleton = SourceSkeleton(tuple(bvh.names), tuple(bvh.parents), bvh.offsets @ BVH_TO_OURS.T)
    # Our pelvis goes where the source's does: below a reference root, or moved by its own channels.
    positions, _ = tree_forward_kinematics(
        torch.as_tensor(offsets[:, 0]), torch.as_tensor(rotations), torch.as_tensor(offsets), skeleton.parents
    )
    pelvis = positions[:, skeleton.index(joint_map["Pelvis"])].numpy()
    pelvis, rotations, fps = _resampled(pelvis, rotations, bvh.frame_time, fps)
    chains = [("Torso", "Spine", "Chest")] if "Chest" in joint_map and "Torso" not in joint_map else []
    return retarget(skeleton, pelvis, rotations, joint_map, fps, shape or BodyShape(), chains, start_xy,
                    source="mocap", meta={**meta, "joint_map": joint_map})


def _resampled(root: np.ndarray, rotations: np.ndarray, frame_time: float, fps: Optional[float]) -> tuple[np.ndarray, np.ndarray, float]:
    """The motion at `fps` (None: the file's own rate, rounded when within 1e-6 of a whole number)."""
    file_fps = 1.0 / frame_time
    file_fps = float(round(file_fps)) if abs(file_fps - round(file_fps)) < 1e-6 else file_fps
    if fps is None or fps == file_fps:
        return root, rotations, file_fps
    if fps <= 0:
        raise UserError(f"fps must be positive, got {fps}")
    root, rotations = resample(np.arange(len(root)) * frame_time, root, rotations, fps)
    return root, rotations, fps
