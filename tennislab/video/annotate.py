"""`tennislab annotate VIDEO... --out DIR`: broadcast video to a kinematic motion dataset.

Per video: camera per frame -> near-player track (mediapipe Pose on court-guided crops) -> 3D pose
(IK to mediapipe's world landmarks) -> global root trajectory (reprojection-optimised) -> contacts
(annotation file or proposed) -> one MotionClip (source="video"). Output layout:

    DIR/dataset.json              manifest (tennislab.motion.dataset), one clip per video
    DIR/NNNNN_<stem>.npz          MotionClip with keypoints2d (T, 33, 3) and camera (T, 3, 4)
    DIR/camera.json               {"format": "tennislab-camera-set", "version": 1, "videos": {stem: entry}};
                                  each entry is that video's camera.json (tennislab.video.camera_track
                                  schema): "P" per frame a 3x4 matrix court metres -> pixels, or null
    DIR/report.json               per video: detection rate, reprojection error, speeds, timings, or the error
    DIR/overlays/<stem>.mp4       court model, keypoints and fitted skeleton drawn on the video
    DIR/config.json               the resolved config and provenance
    DIR/.cache/<stem>/*.npz       per-stage results (camera, track, ik, root); a re-run with the same
                                  inputs and settings resumes after the last finished stage

A bad video (unreadable, odd frame rate, no court, no player) is reported and skipped; the others go
on. Final files are staged in a temporary folder and moved into DIR only once every video is done.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any, Callable, Optional

import numpy as np
import torch
import tyro

from tennislab.config import to_dict, write_resolved_config
from tennislab.errors import UserError
from tennislab.humanoid.builder import validate_shape
from tennislab.humanoid.skeleton import BodyShape, joint_offsets
from tennislab.io import write_json, write_npz
from tennislab.kinematics.fk import forward_kinematics
from tennislab.kinematics.rotations import quat_to_matrix
from tennislab.motion.clip import MotionClip
from tennislab.motion.dataset import write_dataset
from tennislab.video.camera_track import CAMERA_FILE, calibrate_video, save_camera_track
from tennislab.video.contacts import ClipLabels, ContactConfig, guess_handedness, load_annotations, propose_contacts, wrist_speeds
from tennislab.video.ik import IKConfig, fit_pose
from tennislab.video.io import VideoInfo, iter_frames, probe_video
from tennislab.video.overlay import write_overlay
from tennislab.video.player_track import TrackConfig, track_near_player
from tennislab.video.root_trajectory import RootConfig, optimise_root

CAMERA_SET_FORMAT = "tennislab-camera-set"
CAMERA_SET_VERSION = 1
KEYPOINT_FORMAT = "mediapipe_pose_33"
MIN_FPS, MAX_FPS = 10.0, 240.0


@dataclasses.dataclass
class AnnotateArgs:
    videos: tyro.conf.Positional[tuple[Path, ...]]
    """broadcast videos (main camera behind the baseline)"""
    out: Path
    """output folder (motion dataset, camera.json, overlays, report)"""
    annotations: Optional[Path] = None
    """JSON or CSV with contact frames and player identity per video (see tennislab.video.contacts)"""
    camera: Optional[Path] = None
    """reuse the per-frame cameras of this camera.json (e.g. an earlier run) instead of calibrating"""
    player_height_m: float = 1.85
    """the body the motion is fit with"""
    max_frames: Optional[int] = None
    """only the first this many frames of each video"""
    min_detection_rate: float = 0.2
    """a video whose near player is found in fewer of its court frames than this is rejected"""
    overlay: bool = True
    """write DIR/overlays/<stem>.mp4"""
    track: TrackConfig = TrackConfig()
    ik: IKConfig = IKConfig()
    root: RootConfig = RootConfig()
    contacts: ContactConfig = ContactConfig()


# ---------------------------------------------------------------- camera.json


def load_cameras(path: Path, stem: str) -> np.ndarray:
    """(T, 3, 4) matrices of video `stem` (NaN where null) from a camera file: either one video's
    camera.json (tennislab calibrate) or an annotate camera set ({"videos": {stem: ...}})."""
    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise UserError(f"camera file not found: {path}") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise UserError(f"{path} is not a readable camera file ({err})") from None
    entry = data.get("videos", {}).get(stem) if isinstance(data, dict) and data.get("format") == CAMERA_SET_FORMAT else data
    if not isinstance(entry, dict) or "P" not in entry:
        raise UserError(f"{path} holds no cameras for video '{stem}'")
    try:
        mats = [np.full((3, 4), np.nan) if P is None else np.asarray(P, dtype=float).reshape(3, 4) for P in entry["P"]]
    except (TypeError, ValueError) as err:
        raise UserError(f"{path}: malformed projection matrix for '{stem}' ({err})") from None
    return np.stack(mats) if mats else np.zeros((0, 3, 4))


def camera_record(info: VideoInfo, cameras: np.ndarray, camera_json: Path) -> dict[str, Any]:
    """One video's entry of DIR/camera.json: the calibration's own camera.json when it made these
    cameras (per-frame focal, centre, status...), else the projection matrices alone."""
    if camera_json.is_file():
        data = json.loads(camera_json.read_text())
        if data.get("n_frames") == len(cameras):
            return data
    return {"format": "tennislab-camera", "version": 1, "video": str(info.path), "width": info.width,
            "height": info.height, "fps": info.fps, "n_frames": int(len(cameras)),
            "P": [None if not np.isfinite(P).all() else P.tolist() for P in cameras]}


def _calibrate(path: Path, max_frames: Optional[int], camera_json: Path) -> np.ndarray:
    """Track the broadcast camera through the clip; its camera.json goes to `camera_json`."""
    track = calibrate_video(path, max_frames=max_frames)
    save_camera_track(camera_json, track)
    return track.projection_matrices()


# ---------------------------------------------------------------- stage cache


def _key(*parts: Any) -> str:
    return hashlib.sha256(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _cached(path: Path, key: str, compute: Callable[[], dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Load a stage's arrays from `path` if it was made with `key`, else compute and store them."""
    if path.is_file():
        try:
            with np.load(path, allow_pickle=False) as data:
                if str(data["key"]) == key:
                    return {k: data[k] for k in data.files if k != "key"}
        except (OSError, ValueError, KeyError):
            pass
    arrays = compute()
    write_npz(path, key=np.array(key), **arrays)
    return arrays


# ---------------------------------------------------------------- one video


@dataclasses.dataclass
class VideoResult:
    clip: MotionClip
    camera_record: dict[str, Any]
    info: VideoInfo
    report: dict[str, Any]


def _joint_positions(root_pos: np.ndarray, rotations: np.ndarray, shape: BodyShape) -> np.ndarray:
    with torch.no_grad():
        pos, _ = forward_kinematics(torch.as_tensor(root_pos), torch.as_tensor(rotations), joint_offsets(shape))
    return pos.numpy()


def annotate_video(path: Path, args: AnnotateArgs, cache_dir: Path, labels: Optional[ClipLabels]) -> VideoResult:
    """Run every stage on one video (resuming from cache_dir); UserError if the video cannot be used."""
    info = probe_video(path)
    if not MIN_FPS <= info.fps <= MAX_FPS:
        raise UserError(f"{path}: odd frame rate {info.fps:g} fps (expected {MIN_FPS:g}-{MAX_FPS:g})")
    stat = path.stat()
    source_key = _key(str(path.resolve()), stat.st_size, stat.st_mtime_ns, args.max_frames)
    shape = BodyShape(height_m=args.player_height_m)
    timings: dict[str, float] = {}
    cpu_timings: dict[str, float] = {}

    def timed(name: str, work: Callable[[], Any]) -> Any:
        """Run one stage, recording wall seconds and this process's CPU seconds (all threads)."""
        t0, c0 = time.perf_counter(), time.process_time()
        out = work()
        timings[name] = round(time.perf_counter() - t0, 3)
        cpu_timings[name] = round(time.process_time() - c0, 3)
        return out

    def stage(name: str, key: str, compute: Callable[[], dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
        return timed(name, lambda: _cached(cache_dir / f"{name}.npz", key, compute))

    cam_key = _key(source_key, str(args.camera))
    camera_json = cache_dir / CAMERA_FILE
    cameras = stage("camera", cam_key, lambda: {"cameras": (
        load_cameras(args.camera, path.stem) if args.camera else _calibrate(path, args.max_frames, camera_json))})["cameras"]
    cameras = _fit_length(cameras, info.n_frames if args.max_frames is None else min(info.n_frames, args.max_frames))
    has_cam = np.isfinite(cameras.reshape(len(cameras), -1)).all(axis=1)
    if not has_cam.any():
        raise UserError(f"{path}: no court found in any frame")

    track_key = _key(cam_key, to_dict(args.track))
    track = stage("track", track_key, lambda: track_near_player(
        iter_frames(path, stop=len(cameras)), cameras, info.fps, args.track).arrays())
    found = track["found"].astype(bool)
    rate = float(found.sum() / has_cam.sum())
    if rate < args.min_detection_rate:
        raise UserError(f"{path}: near player found in only {found.sum()} of {has_cam.sum()} court frames")

    ik_key = _key(track_key, to_dict(args.ik), args.player_height_m)
    ik = stage("ik", ik_key, lambda: dataclasses.asdict(fit_pose(
        track["world_landmarks"], track["keypoints2d"], cameras, found, shape, args.ik)))
    root_key = _key(ik_key, to_dict(args.root))
    root = stage("root", root_key, lambda: dataclasses.asdict(optimise_root(
        ik["rotations"], track["keypoints2d"], cameras, found, info.fps, shape, args.root)))

    valid = found & has_cam
    joints = _joint_positions(root["root_pos"], root["rotations"], shape)
    speeds = wrist_speeds(joints, info.fps)
    labels = labels or ClipLabels()
    if labels.handedness is not None:
        handedness, handedness_from = labels.handedness, "annotation"
    else:
        handedness, guessed = guess_handedness(speeds, valid)
        handedness_from = "wrist speed" if guessed else "default"
    if labels.contacts is not None:
        contacts, contacts_source = [c for c in labels.contacts if 0 <= c.frame < len(cameras)], "annotation"
    else:
        root_mats = quat_to_matrix(torch.as_tensor(root["rotations"][:, 0])).numpy()
        contacts = propose_contacts(joints, root_mats, valid, info.fps, handedness, args.contacts)
        contacts_source = "proposed"

    root_speed = np.linalg.norm(np.gradient(root["root_pos"][:, :2], axis=0), axis=1) * info.fps
    report = {
        "video": str(path), "frames": int(len(cameras)), "fps": info.fps, "size": [info.width, info.height],
        "court_frames": int(has_cam.sum()), "player_frames": int(found.sum()), "detection_rate": round(rate, 4),
        "reprojection_px_median": _rounded(np.nanmedian(root["reprojection_px"][valid])),
        "reprojection_px_p90": _rounded(np.nanpercentile(root["reprojection_px"][valid], 90)),
        "ik_direction_error_deg_median": _rounded(np.degrees(np.nanmedian(ik["direction_error"][valid]))),
        "root_speed_mps_max": _rounded(root_speed[valid].max()),
        "root_speed_mps_p95": _rounded(np.percentile(root_speed[valid], 95)),
        "root_x_range": [_rounded(v) for v in _span(root["root_pos"][valid, 0])],
        "root_y_range": [_rounded(v) for v in _span(root["root_pos"][valid, 1])],
        "handedness": handedness, "handedness_source": handedness_from, "contacts": [c.frame for c in contacts], "contacts_source": contacts_source,
        "seconds": timings, "cpu_seconds": cpu_timings,
    }
    clip = MotionClip(
        fps=info.fps, root_pos=root["root_pos"], rotations=root["rotations"], shape=shape, source="video",
        player=labels.player or "unknown", handedness=handedness, backhand=labels.backhand or "two",
        contacts=contacts, valid=valid, keypoints2d=track["keypoints2d"], camera=cameras,
        meta={"name": path.stem, "video": str(path), "keypoints": KEYPOINT_FORMAT, "contacts_source": contacts_source,
              "backhand_labelled": labels.backhand is not None, "handedness_source": handedness_from,
              "detection_rate": report["detection_rate"], "reprojection_px_median": report["reprojection_px_median"]},
    )
    if args.overlay:
        timed("overlay", lambda: write_overlay(args.out / "overlays" / f"{path.stem}.mp4", iter_frames(path, stop=len(cameras)),
                                               info.fps, cameras, track["keypoints2d"], joints, valid))
    return VideoResult(clip, camera_record(info, cameras, camera_json), info, report)


def _fit_length(cameras: np.ndarray, n: int) -> np.ndarray:
    """Cameras cut or NaN-padded to the video's n frames (a camera file may cover more or fewer)."""
    out = np.full((n, 3, 4), np.nan)
    out[: min(n, len(cameras))] = cameras[:n]
    return out


def _span(x: np.ndarray) -> tuple[float, float]:
    return float(x.min()), float(x.max())


def _rounded(x: float) -> Optional[float]:
    return None if not np.isfinite(x) else round(float(x), 3)


# ---------------------------------------------------------------- command


def _publish(stage_dir: Path, out: Path) -> None:
    """Move every staged file into `out`, the dataset manifest last (readers see all or nothing new)."""
    files = sorted(stage_dir.iterdir(), key=lambda p: p.name == "dataset.json")
    for f in files:
        os.replace(f, out / f.name)


_HANDEDNESS_SOURCES = {"annotation": "annotated", "wrist speed": "from the wrist speeds",
                       "default": "assumed: the wrists told nothing; set it with --annotations"}


def run(args: AnnotateArgs) -> None:
    """Annotate every video; report failures per video; publish the dataset of those that worked."""
    if not args.videos:
        raise UserError("give at least one video")
    stems = [p.stem for p in args.videos]
    if len(set(stems)) != len(stems):
        raise UserError("videos must have distinct file names (their stems name the clips)")
    if args.out.exists() and not args.out.is_dir():
        raise UserError(f"--out {args.out} exists and is not a folder")
    validate_shape(BodyShape(height_m=args.player_height_m))
    if args.max_frames is not None and args.max_frames < 1:
        raise UserError(f"--max-frames must be at least 1, got {args.max_frames}")
    if not 0.0 <= args.min_detection_rate <= 1.0:
        raise UserError(f"--min-detection-rate must lie in [0, 1], got {args.min_detection_rate}")
    labels = load_annotations(args.annotations) if args.annotations else {}
    args.out.mkdir(parents=True, exist_ok=True)
    results: list[VideoResult] = []
    failures: dict[str, str] = {}
    for path in args.videos:
        try:
            results.append(annotate_video(path, args, args.out / ".cache" / path.stem, labels.get(path.stem)))
            r = results[-1].report
            print(f"{path.name}: player in {r['player_frames']}/{r['frames']} frames, reprojection "
                  f"{r['reprojection_px_median']} px median, {len(r['contacts'])} contacts ({r['contacts_source']}), "
                  f"{r['handedness']}-handed ({_HANDEDNESS_SOURCES[r['handedness_source']]})")
        except UserError as err:
            failures[str(path)] = str(err)
            print(f"{path.name}: skipped: {err}")
    if not results:
        raise UserError(f"no video could be annotated ({len(failures)} failed; see messages above)")
    stage_dir = Path(tempfile.mkdtemp(prefix=".staging-", dir=args.out))
    try:
        write_dataset(stage_dir, (r.clip for r in results), info={"command": "tennislab annotate", "videos": [str(p) for p in args.videos]})
        write_json(stage_dir / CAMERA_FILE, {"format": CAMERA_SET_FORMAT, "version": CAMERA_SET_VERSION,
                                             "videos": {r.info.path.stem: r.camera_record for r in results}})
        write_json(stage_dir / "report.json", {"videos": {r.info.path.stem: r.report for r in results}, "failed": failures})
        write_resolved_config(args, stage_dir)
        _publish(stage_dir, args.out)
    finally:
        shutil.rmtree(stage_dir, ignore_errors=True)
    print(f"wrote {len(results)} clip(s) to {args.out}" + (f"; {len(failures)} video(s) failed" if failures else ""))
