"""A viser web viewer of an :class:`~twin.viz.episode.Episode`: the city, users and UAVs moving.

One :class:`Viewer` serves one episode to every browser that connects: the city (all buildings
in one mesh, on a dark slate ramp by height), roads and sidewalks, users by class (magenta URLLC,
cyan eMBB), orange UAVs with labels, trails and a line to the ground, green LoS / dark red NLoS
links, the URLLC mobility discs filled by the coverage check's verdict and their samples; a
timeline slider with play / pause; layer toggles; UAV altitude and coverage readouts; click near
a user to see its P_f history. The camera starts oblique over the UAVs (docs/VIEWING.md says why
each choice). Positions are sent as float32 (viser's float16 default is ~1 m off at 1.5 km).
"""

from __future__ import annotations

import errno
import logging
import socket
import threading
from typing import Any

import numpy as np

from twin.errors import TwinError
from twin.viz import layers
from twin.viz.episode import Episode, Frame

log = logging.getLogger(__name__)

PICK_RADIUS_M = 25.0
"""A click selects the nearest user within this distance of the clicked ground point [m]."""
USER_POINT_M = {0: 12.0, 1: 9.0, -1: 4.0}
"""User marker diameter by class (URLLC, eMBB, unserved) [m]: visible when the whole city is in view."""
UAV_RADIUS_M = 20.0
CAMERA_FOV_DEG = 50.0
CAMERA_PAN_RIGHT = 0.18
"""How far the camera's target sits right of the action's centre (a share of its half-size), so
that the action is centred in the part of the page the control panel leaves free."""
_EMPTY_MESH = (np.zeros((3, 3), dtype=np.float32), np.array([[0, 1, 2]], dtype=np.uint32))
"""A degenerate triangle: what a disc layer holds when no disc is drawn (a mesh needs a face)."""


def check_port(host: str, port: int) -> None:
    """TwinError unless ``host:port`` can be bound (viser itself would silently pick another)."""
    if not 0 < port < 65536:
        raise TwinError(f"port {port} is out of range; pick one in 1-65535 with --port")
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError as e:
            if e.errno == errno.EADDRINUSE:
                raise TwinError(f"port {port} is in use; pick another with --port") from None
            raise TwinError(f"cannot listen on {host}:{port} ({e.strerror}); pick another --host or --port") from None


class Viewer:
    """Serve ``episode`` over ``scenario``'s city at http://host:port (starts at once)."""

    def __init__(self, scenario: Any, episode: Episode, host: str = "127.0.0.1", port: int = 8080,
                 fps: float = 10.0) -> None:
        if not episode.frames:
            raise TwinError("nothing to show: the episode has no frames; give --steps >= 1")
        check_port(host, port)
        import viser

        self.scenario = scenario
        self.episode = episode
        self.fps = float(fps)
        self.server = viser.ViserServer(host=host, port=port, label=f"twin · {episode.scenario_name}", verbose=False)
        if self.server.get_port() != port:  # lost a race for the port
            self.server.stop()
            raise TwinError(f"port {port} is in use; pick another with --port")
        self.url = f"http://{host}:{port}"
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._stop_requested = threading.Event()
        self._frame = -1
        self._selected: int | None = None
        self._playing = False
        self._h = episode.user_height_m
        self._build_scene()
        self._build_gui()
        self.show(0)
        self._player = threading.Thread(target=self._play_loop, name="twin-viewer-play", daemon=True)
        self._player.start()

    # ------------------------------------------------------------------ scene
    def _build_scene(self) -> None:
        sc = self.server.scene
        city = self.scenario.city
        sc.set_up_direction("+z")
        self.server.gui.configure_theme(dark_mode=True, show_share_button=False, control_width="medium")
        self._frame_camera(city)
        gv, gf = layers.ground_quad(city.bounds)
        self.ground = sc.add_mesh_simple("/city/ground", gv, gf, color=layers.GROUND_COLOR, receive_shadow=False,
                                         cast_shadow=False)
        self.buildings = self._add_buildings(city)
        self.roads = []
        for kind, strips in layers.lane_strips(city.lanes, z_m=0.3).items():
            segs = layers.strips_to_segments(strips)
            self.roads.append(sc.add_line_segments(f"/city/{kind}", segs, layers.LANE_COLORS.get(kind, (128, 128, 128)),
                                                   thickness=1.5 if kind == "road" else 1.0,
                                                   thickness_units="screen"))
        z3 = np.zeros((0, 3), dtype=np.float32)
        seg0 = np.zeros((0, 2, 3), dtype=np.float32)
        # the coverage check's mobility discs, filled by its verdict (under the users, over the ground)
        dv, df = _EMPTY_MESH
        self.discs = {ok: sc.add_mesh_simple(f"/coverage/discs/{'verified' if ok else 'unverified'}", dv, df,
                                             color=layers.VERIFIED_COLOR if ok else layers.UNVERIFIED_COLOR,
                                             opacity=0.6, side="double", cast_shadow=False, receive_shadow=False)
                      for ok in (True, False)}
        self.regions = sc.add_line_segments("/coverage/regions", seg0, layers.UNVERIFIED_COLOR, thickness=1.5,
                                            thickness_units="screen")
        self.samples = {los: sc.add_point_cloud(f"/coverage/samples/{'los' if los else 'nlos'}", z3,
                                                layers.LOS_COLOR if los else layers.NLOS_COLOR, point_size=1.5,
                                                precision="float32") for los in (True, False)}
        # users by class: large enough to be seen from the whole city's distance [m]
        self.users = {code: sc.add_point_cloud(f"/users/{name}", z3, np.zeros((0, 3), np.uint8),
                                               point_size=USER_POINT_M[code], precision="float32",
                                               point_shape="circle", point_shading="flat")
                      for code, name in layers.CLASS_NAMES.items()}
        self.links = {los: sc.add_line_segments(f"/links/{'los' if los else 'nlos'}", seg0,
                                                layers.LOS_COLOR if los else layers.NLOS_COLOR,
                                                thickness=2.5 if los else 1.0, thickness_units="screen")
                      for los in (True, False)}
        self.trails = sc.add_line_segments("/uavs/trails", seg0, layers.UAV_COLOR, thickness=1.5,
                                           thickness_units="screen")
        self.stems = sc.add_line_segments("/uavs/stems", seg0, layers.UAV_COLOR, thickness=1.0,
                                          thickness_units="screen")
        self.uav_nodes = []
        for j in range(self.episode.uav_count):
            node = sc.add_icosphere(f"/uavs/uav{j}", radius=UAV_RADIUS_M, color=layers.UAV_COLOR, subdivisions=2,
                                    cast_shadow=False)
            sc.add_label(f"/uavs/uav{j}/label", f"UAV {j}", position=(0.0, 0.0, UAV_RADIUS_M + 6.0),
                         anchor="bottom-center")
            self.uav_nodes.append(node)
        self.marker = sc.add_line_segments("/selected", seg0, (255, 255, 255), thickness=3.0, thickness_units="screen")
        sc.on_click()(self._on_click)

    def _frame_camera(self, city: Any) -> None:
        """Start every client's camera looking obliquely at where the episode happens: the UAVs over
        the whole episode, and the ground under them."""
        pts = np.concatenate([fr.uavs for fr in self.episode.frames])
        ground = pts.copy()
        ground[:, 2] = 0.0
        x0, y0, x1, y1 = city.bounds
        position, look_at = layers.camera_for(np.concatenate([pts, ground]), fov_deg=CAMERA_FOV_DEG,
                                             pan_right=CAMERA_PAN_RIGHT)
        cam = self.server.initial_camera
        cam.fov = float(np.radians(CAMERA_FOV_DEG))
        cam.position = tuple(float(v) for v in position)
        cam.look_at = tuple(float(v) for v in look_at)
        cam.up = (0.0, 0.0, 1.0)
        cam.far = 20.0 * max(x1 - x0, y1 - y0)

    def _add_buildings(self, city: Any) -> Any:
        import trimesh

        verts, faces, colors, _ = layers.building_soup(city.mesh)
        if not len(faces):
            return None
        # glTF vertex colours are linear; convert from sRGB so the ramp looks as in rerun
        linear = (np.power(colors / 255.0, 2.2) * 255.0).round().astype(np.uint8)
        mesh = trimesh.Trimesh(verts, faces, vertex_colors=linear, process=False)
        return self.server.scene.add_mesh_trimesh("/city/buildings", mesh)

    # ------------------------------------------------------------------ gui
    def _build_gui(self) -> None:
        gui = self.server.gui
        ep = self.episode
        gui.add_markdown(f"**twin** · `{ep.scenario_name}` · pilot: {ep.pilot} · P_f: {ep.method}")
        self.legend = gui.add_html(layers.legend_html())
        with gui.add_folder("Timeline"):
            self.slider = gui.add_slider("frame", min=0, max=len(ep.frames) - 1, step=1, initial_value=0)
            self.clock = gui.add_text("time [s]", f"{ep.frames[0].t_s:.0f}", disabled=True)
            self.play = gui.add_button("Play", icon=None)
            self.speed = gui.add_dropdown("speed", ("1x", "2x", "5x", "10x"), initial_value="1x")
        with gui.add_folder("Layers"):
            self.toggles = {
                "buildings": gui.add_checkbox("buildings", True),
                "roads": gui.add_checkbox("roads", True),
                "users URLLC": gui.add_checkbox("users URLLC", True),
                "users eMBB": gui.add_checkbox("users eMBB", True),
                "other users": gui.add_checkbox("other users", True),
                "LoS links": gui.add_checkbox("LoS links", True),
                "mobility regions": gui.add_checkbox("mobility regions", True),
                "samples": gui.add_checkbox("samples", False),
                "UAV trails": gui.add_checkbox("UAV trails", True),
            }
        with gui.add_folder("UAVs"):
            self.uav_info = gui.add_markdown("")
        with gui.add_folder("Selected user"):
            self.user_info = gui.add_markdown("Click near a user in the scene.")
            self.pf_plot = gui.add_uplot((np.zeros(1), np.zeros(1)), (
                {"label": "t [s]"}, {"label": "P_f", "stroke": "red", "width": 2}), title="P_f history",
                height=180, visible=False)
        self.slider.on_update(lambda _e: self.show(int(self.slider.value)))
        self.play.on_click(lambda _e: self.toggle_play())
        for t in self.toggles.values():
            t.on_update(lambda _e: self._apply_toggles())
        self._apply_toggles()  # the layers start as their boxes say (the samples start hidden)

    def _apply_toggles(self) -> None:
        on = {k: bool(v.value) for k, v in self.toggles.items()}
        if self.buildings is not None:
            self.buildings.visible = on["buildings"]
        for r in self.roads:
            r.visible = on["roads"]
        self.users[0].visible = on["users URLLC"]
        self.users[1].visible = on["users eMBB"]
        self.users[-1].visible = on["other users"]
        for h in self.links.values():
            h.visible = on["LoS links"]
        self.regions.visible = on["mobility regions"]
        for h in self.discs.values():
            h.visible = on["mobility regions"]
        for h in self.samples.values():
            h.visible = on["samples"]
        self.trails.visible = on["UAV trails"]
        self.stems.visible = on["UAV trails"]

    # ------------------------------------------------------------------ playback
    def toggle_play(self) -> None:
        self._playing = not self._playing
        self.play.label = "Pause" if self._playing else "Play"

    def _play_loop(self) -> None:
        while not self._stop.is_set():
            mult = float(str(self.speed.value).rstrip("x") or 1)
            self._stop.wait(1.0 / (self.fps * mult))
            if self._playing and not self._stop.is_set():
                nxt = (self._frame + 1) % len(self.episode.frames)
                self.slider.value = nxt  # fires on_update -> show()

    def show(self, i: int) -> None:
        """Draw frame ``i`` (its users, UAVs, links and the latest coverage check)."""
        with self._lock:
            if i == self._frame:
                return
            self._frame = i
            f = self.episode.frames[i]
            with self.server.atomic():
                self._draw_frame(f, i)
            self.clock.value = f"{f.t_s:.0f}"

    def _draw_frame(self, f: Frame, i: int) -> None:
        h = self._h
        for code, handle in self.users.items():
            sel = f.user_class == code
            z = max(h, 0.5 * USER_POINT_M[code] + 0.5)  # a marker faces the camera: keep it above the ground
            handle.points = np.column_stack([f.xy[sel], np.full(int(sel.sum()), z)]).astype(np.float32)
            handle.colors = layers.user_colors(f.user_class[sel], f.kind[sel])
        for los, handle in self.links.items():
            sel = (f.serving >= 0) & (f.los == los)
            a = np.column_stack([f.xy[sel], np.full(int(sel.sum()), h)])
            handle.points = np.stack([a, f.uavs[f.serving[sel]]], axis=1).astype(np.float32)
        for j, node in enumerate(self.uav_nodes):
            node.position = tuple(float(v) for v in f.uavs[j])
        ground = f.uavs.copy()
        ground[:, 2] = 0.0
        self.stems.points = np.stack([f.uavs, ground], axis=1).astype(np.float32)
        lo = max(0, i - int(120.0 / self.episode.dt_s))
        path = np.stack([fr.uavs for fr in self.episode.frames[lo:i + 1]])  # (k, m, 3)
        segs = np.stack([path[:-1], path[1:]], axis=2).reshape(-1, 2, 3) if len(path) > 1 else np.zeros((0, 2, 3))
        self.trails.points = segs.astype(np.float32)
        chk = self.episode.checks[f.decision] if f.decision < len(self.episode.checks) else None
        if chk is not None:
            ring = layers.circles(chk.center, chk.radius, h + 0.3, n=24)
            self.regions.points = np.stack([ring[:, :-1], ring[:, 1:]], axis=2).reshape(-1, 2, 3)
            for ok, handle in self.discs.items():
                sel = chk.q_u == ok
                v, fc = layers.discs(chk.center[sel], chk.radius[sel], h + 0.2) if sel.any() else _EMPTY_MESH
                handle.vertices, handle.faces = v, fc
            for los, handle in self.samples.items():
                xy = chk.samples[(chk.samples_los == los) & chk.inside]
                handle.points = np.column_stack([xy, np.full(len(xy), h)]).astype(np.float32)
        self._readouts(f, chk)
        self._draw_selection(f)

    def _readouts(self, f: Frame, chk: Any) -> None:
        rows = ["| UAV | alt [m] | users | LoS | Mbit/s |", "|---|---|---|---|---|"]
        for j in range(len(f.uavs)):
            mine = f.serving == j
            los = f"{f.los[mine].mean():.0%}" if mine.any() else "-"
            rows.append(f"| {j} | {f.uavs[j, 2]:.0f} | {int(mine.sum())} | {los} | {f.rate_bps[mine].sum() / 1e6:.0f} |")
        served = f.user_class >= 0
        cov = f"{(f.serving[served] >= 0).mean():.0%}" if served.any() else "-"
        ver = f"{chk.q_u.mean():.0%}" if chk is not None and len(chk.q_u) else "-"
        rows.append("")
        rows.append(f"t = {f.t_s:.0f} s · served users {cov} · URLLC verified (P_f < eps) {ver}")
        self.uav_info.content = "\n".join(rows)

    # ------------------------------------------------------------------ picking
    def _on_click(self, event: Any) -> None:
        o = np.asarray(event.ray_origin, dtype=np.float64)
        d = np.asarray(event.ray_direction, dtype=np.float64)
        if abs(d[2]) < 1e-9:
            return
        s = (self._h - o[2]) / d[2]
        if s <= 0:
            return
        self.select_at((o + s * d)[:2])

    def select_at(self, xy: np.ndarray) -> int | None:
        """Select the user nearest the ground point ``xy`` [m] (within PICK_RADIUS_M); returns its column."""
        f = self.episode.frames[self._frame]
        if not len(f.users):
            return None
        dist = np.linalg.norm(f.xy.astype(np.float64) - np.asarray(xy, dtype=np.float64)[None], axis=1)
        k = int(dist.argmin())
        if dist[k] > PICK_RADIUS_M:
            return None
        self._selected = int(f.users[k])
        self._describe_selection()
        self._draw_selection(f)
        return self._selected

    def _describe_selection(self) -> None:
        u = self._selected
        if u is None:
            return
        tr = self.scenario.traffic
        cls = layers.CLASS_NAMES[int(tr.user_class[u])]
        kind = ("pedestrian", "vehicle")[int(tr.kind[u])]
        ts, ps = self.episode.pf_history(u)
        if len(ts):
            self.user_info.content = (f"**{tr.ids[u]}** · {cls} {kind} · P_f now {ps[-1]:.3f}, "
                                      f"max {ps.max():.3f} over {len(ts)} checks")
            self.pf_plot.data = (ts, ps)
            self.pf_plot.visible = True
        else:
            why = "only URLLC users are verified" if cls != "urllc" else "not checked in this run"
            self.user_info.content = f"**{tr.ids[u]}** · {cls} {kind} · no P_f ({why})"
            self.pf_plot.visible = False

    def _draw_selection(self, f: Frame) -> None:
        hit = np.flatnonzero(f.users == self._selected) if self._selected is not None else np.zeros(0, int)
        if not hit.size:
            self.marker.points = np.zeros((0, 2, 3), dtype=np.float32)
            return
        ring = layers.circles(f.xy[hit].astype(np.float64), np.array([8.0]), self._h + 0.5, n=16)[0]
        self.marker.points = np.stack([ring[:-1], ring[1:]], axis=1)

    # ------------------------------------------------------------------ lifetime
    def request_stop(self) -> None:
        """Ask :meth:`serve_forever` to return (safe from a signal handler)."""
        self._stop_requested.set()

    def serve_forever(self) -> None:
        """Block until interrupted (Ctrl-C) or :meth:`request_stop`, then stop cleanly."""
        try:
            while not self._stop_requested.wait(0.2):
                pass
        except KeyboardInterrupt:
            pass
        finally:
            self.stop()

    def stop(self) -> None:
        """Stop playback and the server; safe to call twice."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._player.join(timeout=2.0)
        self.server.stop()
