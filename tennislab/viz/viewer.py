"""`tennislab view`: a session or rally in the browser (viser), to play, scrub and inspect shots.

The server holds the record's court, players and ball as three.js meshes (viewer_scene makes them
from the simulation's own MuJoCo model) and moves the players' geoms to the precomputed poses of
the shown frame. Any number of browsers can connect; the playback state and camera presets are
shared by all of them.
"""

from __future__ import annotations

import dataclasses
import socket
import threading
import time
from pathlib import Path
from typing import Optional

import numpy as np
import trimesh
import tyro
import viser

from tennislab.court.scene import BALL_RADIUS, LINE_TOP_Z, SUN_DIRECTION, surface_style
from tennislab.errors import UserError
from tennislab.eval.record import MatchRecord
from tennislab.viz.render import TRAIL_RADIUS, TRAIL_RGBA
from tennislab.viz.viewer_browser import screenshot
from tennislab.viz.viewer_scene import (
    VIEW_NAMES,
    GeomVisual,
    geom_visual,
    geom_poses,
    record_world,
    shot_details,
    shot_frame,
    shot_label,
    split_geoms,
    trail,
    view,
)

SPEEDS = ("0.1", "0.25", "0.5", "1", "2")
BALL_RGB = (217, 242, 38)
BOUNCE_IN_RGB, BOUNCE_OUT_RGB = (40, 220, 60), (230, 40, 40)
# three.js tone-maps (ACES) and has no MuJoCo headlight: these brighten the scene so that the
# court comes out near its measured colour (looked at on screenshots; not an exact match).
AMBIENT_INTENSITY = 1.15
SUN_INTENSITY = 1.6
MARKER_Z = LINE_TOP_Z + 0.004  # shot markers lie just above the painted lines
NEAR_PLANE_M = 0.2             # a close near plane would waste depth precision at broadcast range


@dataclasses.dataclass
class ViewArgs:
    record: tyro.conf.Positional[Path]
    """match record (.npz) of a session or rally"""
    port: int = 8080
    """port to serve on (the next free one if it is taken; 0: any free port)"""
    host: str = "127.0.0.1"
    """address to listen on (0.0.0.0: reachable from other machines)"""
    camera: str = "broadcast"
    """first view: broadcast, side, high or far"""
    trail: int = 15
    """frames of fading ball trail behind the ball (0: none)"""
    shot: Optional[int] = None
    """shot to show first (its number in the shot list, from 1)"""
    frame: Optional[int] = None
    """frame to show first (after --shot, if both)"""
    screenshot: Optional[Path] = None
    """save the page as seen by headless chromium to this PNG and exit, instead of serving"""


class MatchViewer:
    """A viser server showing one MatchRecord; `url` is where to open it."""

    def __init__(self, record: MatchRecord, host: str = "127.0.0.1", port: int = 8080,
                 camera: str = "broadcast", trail_length: int = 15):
        if camera not in VIEW_NAMES:
            raise UserError(f"unknown camera '{camera}' (choose from {', '.join(VIEW_NAMES)})")
        if trail_length < 0:
            raise UserError(f"--trail must be >= 0, got {trail_length}")
        _check_can_listen(host, port)
        self.record, self.trail_length = record, trail_length
        model, qpos = record_world(record)
        static, moving = split_geoms(model)
        self.poses = geom_poses(model, qpos, moving)
        self.frame = 0
        self.playing = False
        self._cursor = 0.0  # fractional frame of the playback
        self._lock = threading.RLock()
        self._stop = threading.Event()

        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self._host = host
        self._setup_scene(record.surface)
        for g in static:
            self._add_geom("court", geom_visual(model, g), model.geom_pos[g], model.geom_quat[g])
        self._geoms = [
            self._add_geom("players", geom_visual(model, g), self.poses.pos[0, k], self.poses.quat[0, k])
            for k, g in enumerate(moving)
        ]
        self._ball = self.server.scene.add_icosphere("/ball", radius=BALL_RADIUS, color=BALL_RGB, subdivisions=2,
                                                     visible=False)
        self._trail = self._add_trail(max(trail_length, 1))
        self._target = self._add_disc("/shot/target", 0.35, (255, 255, 255), 0.45)
        self._bounce = self._add_disc("/shot/bounce", 0.12, BOUNCE_IN_RGB, 0.9)
        self._camera_known: set[int] = set()
        self.server.on_client_connect(self._on_connect)
        self._setup_gui()
        self.set_view(camera)
        self._render(0)
        self._thread = threading.Thread(target=self._play_loop, daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        host = "127.0.0.1" if self._host in ("0.0.0.0", "::", "") else self._host
        return f"http://{host}:{self.server.get_port()}/"

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.server.stop()

    # -- scene ---------------------------------------------------------------------------

    def _setup_scene(self, surface: str) -> None:
        scene = self.server.scene
        scene.set_up_direction("+z")
        scene.configure_environment_map(None)
        scene.configure_default_lights(enabled=False)
        scene.add_light_ambient("/light/ambient", intensity=AMBIENT_INTENSITY)
        sun = np.asarray(SUN_DIRECTION) / np.linalg.norm(SUN_DIRECTION)
        # a directional light shines from its position toward the origin
        scene.add_light_directional("/light/sun", intensity=SUN_INTENSITY, cast_shadow=True,
                                    position=tuple(-40.0 * sun))
        stands = np.asarray(surface_style(surface).stands)
        # the arena's dark stands as the background, darker overhead (as the MuJoCo skybox)
        ramp = np.linspace(0.4, 1.0, 64)[:, None, None] * stands[None, None, :]
        scene.set_background_image((np.repeat(ramp, 4, axis=1) * 255).astype(np.uint8), format="png")
        self.server.gui.configure_theme(show_share_button=False, control_width="medium")
        self.server.initial_camera.near = NEAR_PLANE_M
        self.server.initial_camera.far = 1000.0

    def _add_geom(self, group: str, visual: GeomVisual, pos: np.ndarray, quat: np.ndarray) -> viser.MeshHandle:
        return self.server.scene.add_mesh_simple(
            f"/{group}/{visual.name}", visual.vertices, visual.faces, color=visual.rgb,
            opacity=visual.opacity if visual.opacity < 1.0 else None,
            side="double" if visual.opacity < 1.0 else "front",
            # only the players cast shadows: the court's would cost software renders time for little
            cast_shadow=group == "players", receive_shadow=True, position=tuple(map(float, pos)),
            wxyz=tuple(map(float, quat)),
        )

    def _add_trail(self, n: int) -> viser.BatchedMeshHandle:
        sphere = trimesh.creation.icosphere(subdivisions=1, radius=TRAIL_RADIUS)
        return self.server.scene.add_batched_meshes_simple(
            "/trail", sphere.vertices, sphere.faces, batched_wxyzs=np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)),
            batched_positions=np.zeros((n, 3)), batched_opacities=np.zeros(n),
            batched_colors=tuple(int(255 * c) for c in TRAIL_RGBA), opacity=1.0, cast_shadow=False,
            receive_shadow=False, lod="off", visible=self.trail_length > 0,
        )

    def _add_disc(self, name: str, radius: float, rgb: tuple[int, int, int], opacity: float) -> viser.MeshHandle:
        disc = trimesh.creation.cylinder(radius=radius, height=0.002, sections=32)
        return self.server.scene.add_mesh_simple(name, disc.vertices, disc.faces, color=rgb, opacity=opacity,
                                                 cast_shadow=False, visible=False)

    def seek(self, frame: int) -> None:
        """Show `frame` (clipped to the record) in every client, the frame slider included."""
        frame = int(np.clip(frame, 0, self.record.num_frames - 1))
        if self._slider.value == frame:
            self._render(frame)
        else:
            self._slider.value = frame  # its callback renders

    def _render(self, frame: int) -> None:
        """Pose the players, ball and trail at `frame`."""
        with self._lock, self.server.atomic():
            self.frame = frame
            for handle, pos, quat in zip(self._geoms, self.poses.pos[frame], self.poses.quat[frame]):
                handle.position, handle.wxyz = pos, quat
            ball = self.record.ball_pos[frame]
            if np.isfinite(ball).all():
                self._ball.position = ball
            self._ball.visible = bool(np.isfinite(ball).all())
            if self.trail_length:
                points, opacity = trail(self.record.ball_pos, frame, self.trail_length)
                self._trail.batched_positions, self._trail.batched_opacities = points, opacity
            self._clock.content = f"{frame / self.record.fps:.2f} s of {self.record.duration_s:.2f} s"

    def set_view(self, name: str) -> None:
        """Move every connected camera (and the one new clients start with) to a preset view."""
        v = view(name)
        initial = self.server.initial_camera
        initial.position, initial.look_at, initial.up, initial.fov = v.position, v.look_at, (0.0, 0.0, 1.0), v.fov_rad
        for client in self.server.get_clients().values():
            if client.client_id not in self._camera_known:
                continue  # not reported its camera yet: it starts from the initial one
            with client.atomic():
                client.camera.up_direction = (0.0, 0.0, 1.0)
                client.camera.position = v.position
                client.camera.look_at = v.look_at
                client.camera.fov = v.fov_rad

    def _on_connect(self, client: viser.ClientHandle) -> None:
        @client.camera.on_update
        def _(_) -> None:
            self._camera_known.add(client.client_id)

    def select_shot(self, i: int) -> None:
        """Jump to shot i (its contact, or launch when missed), pause, and mark its target and bounce."""
        shots = self.record.shots
        self._set_playing(False)
        self._details.content = shot_details(shots, i, [p.name for p in self.record.players])
        target, bounce = shots["target"][i], shots["bounce"][i]
        with self.server.atomic():
            self._target.visible = bool(np.isfinite(target).all())
            if self._target.visible:
                self._target.position = (*target, MARKER_Z)
            self._bounce.visible = bool(np.isfinite(bounce).all())
            if self._bounce.visible:
                self._bounce.position = (*bounce, MARKER_Z + 0.001)
                self._bounce.color = BOUNCE_IN_RGB if shots["bounce_in"][i] else BOUNCE_OUT_RGB
        self.seek(shot_frame(shots, i))

    # -- controls ------------------------------------------------------------------------

    def _setup_gui(self) -> None:
        gui, record = self.server.gui, self.record
        with gui.add_folder("Playback"):
            self._play = gui.add_button("Play", icon=viser.Icon.PLAYER_PLAY)
            self._slider = gui.add_slider("Frame", min=0, max=max(record.num_frames - 1, 1), step=1, initial_value=0)
            self._speed = gui.add_dropdown("Speed", SPEEDS, initial_value="1")
            self._clock = gui.add_markdown("")
        with gui.add_folder("Camera"):
            self._views = gui.add_button_group("View", VIEW_NAMES)
        with gui.add_folder("Shots"):
            labels = [shot_label(record.shots, i, record.fps) for i in range(len(record.shots))]
            self._shot_list = gui.add_dropdown("Shot", labels or ["(no shots)"], disabled=not labels)
            self._details = gui.add_markdown("Pick a shot to jump to it." if labels else "")
        self._shot_labels = labels

        @self._play.on_click
        def _(_) -> None:
            self._set_playing(not self.playing)

        @self._slider.on_update
        def _(_) -> None:
            value = int(self._slider.value)
            if int(self._cursor) != value:  # a user scrubbed: playback goes on from there
                self._cursor = float(value)
            self._render(value)

        @self._views.on_click
        def _(_) -> None:
            self.set_view(self._views.value)

        @self._shot_list.on_update
        def _(_) -> None:
            if self._shot_list.value in labels:
                self.select_shot(labels.index(self._shot_list.value))

    def _set_playing(self, playing: bool) -> None:
        self.playing = playing
        self._play.label = "Pause" if playing else "Play"
        self._play.icon = viser.Icon.PLAYER_PAUSE if playing else viser.Icon.PLAYER_PLAY

    def _play_loop(self) -> None:
        """Advance the slider at the record's rate times the chosen speed while playing (looping)."""
        last = time.perf_counter()
        while not self._stop.wait(1.0 / self.record.fps):
            now = time.perf_counter()
            if self.playing:
                step = (now - last) * self.record.fps * float(self._speed.value)
                self._cursor = (self._cursor + step) % self.record.num_frames
                self.seek(int(self._cursor))
            last = now


def _check_can_listen(host: str, port: int) -> None:
    """viser retries the next port on any bind error, forever for a host that is not ours: check first."""
    if not 0 <= port <= 65535:
        raise UserError(f"--port must be in 0..65535, got {port}")
    try:
        infos = socket.getaddrinfo(host, 0, type=socket.SOCK_STREAM)
        with socket.socket(infos[0][0], socket.SOCK_STREAM) as sock:
            sock.bind(infos[0][4])
    except OSError as err:
        raise UserError(f"cannot listen on host '{host}': {err.strerror or err}") from None


def run(args: ViewArgs) -> None:
    """Serve the record until interrupted (or save one screenshot of it)."""
    record = MatchRecord.load(args.record)
    if args.shot is not None and not 1 <= args.shot <= len(record.shots):
        raise UserError(f"--shot {args.shot} is not in the record's shots 1..{len(record.shots)}")
    if args.frame is not None and not 0 <= args.frame < record.num_frames:
        raise UserError(f"--frame {args.frame} is outside the record's frames 0..{record.num_frames - 1}")
    if args.screenshot is not None and args.screenshot.suffix != ".png":
        raise UserError(f"--screenshot writes a PNG, got {args.screenshot}")
    viewer = MatchViewer(record, host=args.host, port=args.port, camera=args.camera, trail_length=args.trail)
    if args.shot is not None:
        viewer.select_shot(args.shot - 1)
    if args.frame is not None:
        viewer.seek(args.frame)
    if args.screenshot is not None:
        try:
            print(f"view: wrote {screenshot(viewer.url, args.screenshot)}")
        finally:
            viewer.close()
        return
    print(f"view: {record.kind} of {len(record.players)} player(s), {record.duration_s:.1f} s, {len(record.shots)} shots"
          f" at {viewer.url} (Ctrl-C to stop)", flush=True)
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        viewer.close()
