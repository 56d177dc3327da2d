"""The 3-D view: the fleet in its lights on a dark field, framed on the show, selectable.

The fleet is one point cloud (one node per drone does not scale: DESIGN's figures), each point an
unlit disc in the drone's show colour (dim grey while its lights are off, darker grey when silent):
one position message per update for the whole fleet. A drone in a precaution wears a red cage (a
batched node holding only those drones), the selected one a white ring and its label. Clicking a
drone selects it: viser reports the click's ray and `ray_pick` finds the drone nearest to it, so no
clickable mesh has to follow the fleet. Only what changed since the last draw is sent (positions to
the centimetre, colours, the halo's drones, visibility): viser casts and compares every assignment. Planned paths
are off by default: the selected drone's path is drawn, and every path on request. `set_route` draws a route of the selected drone (the contingency route
the drone would fly if it aborted now, once the show carries one).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from choreography.showfile import Show

from ._viser import put, put_position
from .fleet import GREY, RED
from .monitor import Snapshot
from .plan import FleetPlan

DRONE_RADIUS_M = 0.45
RING_RADIUS_M = 1.3
HALO_RADIUS_M = 1.8
FOV_RAD = 50.0 * math.pi / 180.0
PICK_SLACK_CM = 8
"""The selection's ring (1.6 m in radius) follows its drone once it is this far off (cm): a
hovering drone's noise moves nothing."""
PICK_RADIUS_M = 1.2
"""A click's ray within this of a drone selects it (the drawn disc is 1.2 m across)..."""
PICK_ANGLE_RAD = 0.01
"""...or within this angle, for drones far enough that the disc is a few pixels (0.6 deg)."""


def ray_pick(p: np.ndarray, origin, direction, radius_m: float = PICK_RADIUS_M,
             angle_rad: float = PICK_ANGLE_RAD) -> int | None:
    """The point a click's ray picks: of the points in front of the origin within `radius_m` of the ray
    or `angle_rad` of its direction, the one the ray passes closest to (by angle), the nearer on a tie.

    Args:
        p: (M, 3) float64 points, m.
        origin: (3,) the ray's origin (the camera), m.
        direction: (3,) its direction (any length but zero).
        radius_m: distance from the ray that picks a point whatever its range.
        angle_rad: angle from the ray that picks a far point.

    Returns:
        The index of the picked point, or None.
    """
    u = np.asarray(direction, dtype=float)
    norm = float(np.linalg.norm(u))
    if len(p) == 0 or not norm > 0.0:
        return None
    u = u / norm
    rel = np.asarray(p, dtype=float) - np.asarray(origin, dtype=float)
    along = rel @ u
    off = np.linalg.norm(rel - along[:, None] * u, axis=1)
    ok = (along > 0.0) & ((off <= radius_m) | (off <= angle_rad * along))
    if not ok.any():
        return None
    k = np.nonzero(ok)[0]
    angle = np.arctan2(off[k], along[k])
    best = k[np.lexsort((along[k], np.round(angle, 6)))[0]]
    return int(best)


def sphere_mesh(radius: float) -> tuple[np.ndarray, np.ndarray]:
    """An icosahedron: (12, 3) float32 vertices, (20, 3) uint32 faces (small spheres need no more)."""
    g = (1 + 5 ** 0.5) / 2
    v = np.array([(-1, g, 0), (1, g, 0), (-1, -g, 0), (1, -g, 0), (0, -1, g), (0, 1, g), (0, -1, -g), (0, 1, -g),
                  (g, 0, -1), (g, 0, 1), (-g, 0, -1), (-g, 0, 1)], dtype=np.float64)
    v = v / np.linalg.norm(v, axis=1, keepdims=True) * radius
    f = np.array([(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4), (11, 10, 2),
                  (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8), (3, 8, 9), (4, 9, 5),
                  (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1)], dtype=np.uint32)
    return v.astype(np.float32), f


def ring_mesh(radius: float, tube: float, segments: int = 24, sides: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """A torus in the horizontal plane.

    Args:
        radius: from the centre to the middle of the tube, m.
        tube: the tube's radius, m.
        segments: around the ring.
        sides: around the tube.

    Returns:
        (vertices (segments * sides, 3) float32, faces (2 * segments * sides, 3) uint32).
    """
    u = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    w = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    uu, ww = np.meshgrid(u, w, indexing="ij")
    r = radius + tube * np.cos(ww)
    v = np.stack([r * np.cos(uu), r * np.sin(uu), tube * np.sin(ww)], axis=-1).reshape(-1, 3)
    faces = []
    for i in range(segments):
        for j in range(sides):
            a, b = i * sides + j, ((i + 1) % segments) * sides + j
            c, e = ((i + 1) % segments) * sides + (j + 1) % sides, i * sides + (j + 1) % sides
            faces += [(a, b, c), (a, c, e)]
    return v.astype(np.float32), np.array(faces, dtype=np.uint32)


def frame(bounds_min, bounds_max, fov_rad: float = FOV_RAD) -> tuple[np.ndarray, np.ndarray]:
    """A camera that frames a box from the south-east and a little above.

    Args:
        bounds_min: (3,) lowest x, y, z, m.
        bounds_max: (3,) highest x, y, z, m.
        fov_rad: vertical field of view.

    Returns:
        (camera position (3,), look-at point (3,)), m, show frame.
    """
    lo, hi = np.asarray(bounds_min, float), np.asarray(bounds_max, float)
    centre = (lo + hi) / 2
    radius = max(float(np.linalg.norm(hi - lo)) / 2, 5.0)
    dist = 1.15 * radius / math.sin(fov_rad / 2)
    direction = np.array([0.35, -1.0, 0.35])
    return centre + dist * direction / np.linalg.norm(direction), centre


class FleetScene:
    """The ground station's 3-D view.

    Args:
        server: the viser server.
        show: the compiled show.
        plan: the fleet's plan (for the selected drone's path).
        on_select: called with a drone number when a drone is clicked in the view.
    """

    def __init__(self, server, show: Show, plan: FleetPlan, on_select: Callable[[int], None]):
        self.server, self.show, self.plan = server, show, plan
        self.on_select = on_select
        scene = server.scene
        v = show.validation
        lo = np.minimum(np.array(v.bounds_min_m), show.home.min(axis=0))
        hi = np.maximum(np.array(v.bounds_max_m), show.home.max(axis=0))
        pos, look = frame(lo, hi)
        server.initial_camera.position = tuple(pos)
        server.initial_camera.look_at = tuple(look)
        server.initial_camera.up = (0.0, 0.0, 1.0)
        server.initial_camera.fov = FOV_RAD
        server.initial_camera.far = 2000.0
        size = max(show.geofence.hard_m[:2])
        scene.add_grid("ground", width=size, height=size, cell_size=10.0, section_size=50.0,
                       cell_color=(48, 52, 58), section_color=(70, 76, 84), plane_opacity=0.0, shadow_opacity=0.0)
        scene.add_point_cloud("pads", show.home.astype(np.float32), (90, 96, 104), point_size=0.35, point_shape="circle")
        segs, cols = [], []
        for box, colour in ((show.geofence.performance_m, (52, 96, 170)), (show.geofence.soft_m, (40, 110, 60)),
                            (show.geofence.hard_m, (150, 40, 40))):
            s = box_segments(box)
            segs.append(s)
            cols.append(np.tile(colour, (len(s), 2, 1)))
        scene.add_line_segments("geofence", np.concatenate(segs).astype(np.float32),
                                np.concatenate(cols).astype(np.uint8), thickness=1.0, thickness_units="screen")
        t = np.arange(0.0, show.duration_s, 1.0)
        pts = np.stack([tr.evaluate(t) for tr in show.trajectories], axis=0)          # (N, T, 3)
        lines = np.stack([pts[:, :-1], pts[:, 1:]], axis=2).reshape(-1, 2, 3)
        self.h_all_paths = scene.add_line_segments("paths", lines.astype(np.float32),
                                                   np.full((len(lines), 2, 3), 70, np.uint8), thickness=1.0,
                                                   thickness_units="screen", visible=False)
        self.h_path = scene.add_spline_catmull_rom("selected/path", np.zeros((2, 3)), color=(120, 200, 255),
                                                   thickness=2.0, thickness_units="screen", visible=False)
        self.h_route = scene.add_spline_catmull_rom("selected/route", np.zeros((2, 3)), color=(255, 170, 60),
                                                    thickness=2.5, thickness_units="screen", visible=False)
        rv, rf = ring_mesh(RING_RADIUS_M, 0.12)
        hv, hf = sphere_mesh(HALO_RADIUS_M)
        one = np.array([[1.0, 0.0, 0.0, 0.0]], np.float32)
        home = show.home[:1].astype(np.float32)
        # A precaution: a red wire cage around the drone, seen from any side and unlike any show light.
        self.h_halo = scene.add_batched_meshes_simple("halo", hv, hf, one, home, batched_colors=(255, 50, 50),
                                                      wireframe=True, cast_shadow=False, receive_shadow=False,
                                                      lod="off", visible=False)
        # The selection's ring and label under one frame: moving the frame moves both (one message).
        self.h_pick = scene.add_frame("pick", show_axes=False, visible=False)
        self.h_ring = scene.add_batched_meshes_simple("pick/ring", rv * 1.25, rf, one, np.zeros((1, 3), np.float32),
                                                      batched_colors=(255, 255, 255), material="toon3",
                                                      cast_shadow=False, receive_shadow=False, lod="off")
        # The drones: unlit points, as bright as the show colour.
        self.h_lights = scene.add_point_cloud("lights", home, (110, 110, 110), point_size=2.0 * DRONE_RADIUS_M + 0.3,
                                              point_shape="circle", visible=False)
        self.h_label = scene.add_label("pick/label", "", position=(0.0, 0.0, 2.0))
        self._order = np.zeros(0, dtype=int)
        self._sent: dict[tuple[int, str], object] = {}
        """(id of a handle, property) -> what was last assigned (a key standing for it)."""
        self._selected: int | None = None
        self._drawn = np.zeros((0, 3))
        """The positions last sent, m (what a click picks from)."""

        @scene.on_click()
        def _(event) -> None:
            self.click(event.ray_origin, event.ray_direction)

    def click(self, origin, direction) -> int | None:
        """A click in the view: select the drone its ray picks (`ray_pick`), if any; returns it."""
        k = ray_pick(self._drawn, origin, direction)
        if k is None or k >= len(self._order):
            return None
        self.on_select(int(self._order[k]))
        return int(self._order[k])

    def show_all_paths(self, on: bool) -> None:
        """Every planned path (grey), or none."""
        self.h_all_paths.visible = on

    def select(self, drone: int | None) -> None:
        """Draw the selected drone's planned path (its ring and label follow at the next draw)."""
        self._selected = drone
        if drone is None or not 1 <= drone <= self.show.n_drones:
            self.h_path.visible = self.h_route.visible = False
            self._set(self.h_pick, "visible", False)
            return
        self._sent.pop((id(self.h_pick), "position"), None)                # placed at the next draw
        self.h_path.points = self.plan.path(drone).astype(np.float32)
        self.h_path.visible = True
        self.h_label.text = f"drone {drone}"

    def set_route(self, points: np.ndarray | None) -> None:
        """Draw a route of the selected drone (e.g. its contingency route from now), or hide it.

        Args:
            points: (T, 3) float64, m, show frame; None hides it.
        """
        if points is None or len(points) < 2:
            self.h_route.visible = False
            return
        put(self.h_route, "points", np.array(points, np.float32))
        self.h_route.visible = True

    def _set(self, handle, name: str, value, key=None) -> bool:
        """Assign a property only when it differs from what this view last sent (`key`, default the value,
        stands for it), through `_viser.put`: viser's own cast and comparison of every assignment costs
        more than the message, and this view already knows what changed."""
        key = value if key is None else key
        slot = (id(handle), name)
        if self._sent.get(slot, _UNSET) == key:
            return False
        if name == "position":
            put_position(handle, value)
        else:
            put(handle, name, value)
        self._sent[slot] = key
        return True

    def draw(self, snap: Snapshot, lights: np.ndarray) -> None:
        """Move the fleet to its reported positions (only what changed since the last draw is sent).

        Positions go out to the centimetre: a fleet on its pads, or a hovering drone's noise under 1 cm,
        sends nothing.

        Args:
            snap: the monitor's snapshot.
            lights: (M, 3) uint8 each drone's show colour now (already dimmed where off).
        """
        n = len(snap.drone)
        if n == 0:
            return
        self._order = snap.drone
        cm = np.rint(snap.p * 100.0).astype(np.int32)
        pos_key = (n, cm.tobytes())
        grey = snap.colour == GREY
        if grey.any():
            lights = lights.copy()
            lights[grey] = (60, 60, 66)
        col_key = (n, np.ascontiguousarray(lights, np.uint8).tobytes())
        moved = self._sent.get((id(self.h_lights), "points"), _UNSET) != pos_key
        pos = (cm / np.float32(100.0)).astype(np.float32) if moved else None
        if moved:
            self._set(self.h_lights, "points", pos, pos_key)
            self._drawn = pos
        self._set(self.h_lights, "colors", np.asarray(lights, np.uint8), col_key)
        self._set(self.h_lights, "visible", True)
        red = np.nonzero(snap.colour == RED)[0]
        if len(red):
            red_key = (red.tobytes(), cm[red].tobytes())
            if self._sent.get((id(self.h_halo), "batched_positions"), _UNSET) != red_key:
                if pos is None:
                    pos = (cm / np.float32(100.0)).astype(np.float32)
                self._set(self.h_halo, "batched_wxyzs", np.tile(np.array([1.0, 0.0, 0.0, 0.0], np.float32),
                                                                 (len(red), 1)), len(red))
                self._set(self.h_halo, "batched_positions", pos[red], red_key)
                self._set(self.h_halo, "batched_colors", np.tile(np.array([255, 40, 40], np.uint8), (len(red), 1)),
                          len(red))
        self._set(self.h_halo, "visible", bool(len(red)))
        sel = self._selected
        k = np.nonzero(snap.drone == sel)[0] if sel is not None else []
        if len(k):
            at = tuple(cm[k[0]].tolist())
            was = self._sent.get((id(self.h_pick), "position"), _UNSET)
            if was is _UNSET or max(abs(x - y) for x, y in zip(at, was)) > PICK_SLACK_CM:
                self._set(self.h_pick, "position", tuple(x / 100.0 for x in at), at)
            self._set(self.h_pick, "visible", True)
        else:
            self._set(self.h_pick, "visible", False)


_UNSET = object()


def box_segments(box) -> np.ndarray:
    """The 12 edges of a geofence box: (12, 2, 3) float64, m (centred on the origin in x, y; z from 0)."""
    hx, hy, h = box[0] / 2, box[1] / 2, box[2]
    c = np.array([[x, y, z] for z in (0.0, h) for x, y in ((-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy))])
    edges = [(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7)]
    return np.array([[c[a], c[b]] for a, b in edges])
