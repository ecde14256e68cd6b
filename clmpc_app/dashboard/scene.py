"""The 3D view: the aircraft rolling by φ, a ghost at the reference model's φ_rm, the
commanded roll angle r as a line across a roll dial, and a ghost per compared run in that
controller's colour (hidden unless compared).

The mesh is ``static/fighter.obj`` (axes x forward, y left, z up). A positive roll angle
lowers the right wing: a rotation by +φ about +x. The camera looks from behind, so a
positive φ turns the aircraft clockwise on screen.
"""

from __future__ import annotations

import math

import numpy as np
import viser

from ..analysis.aircraft import (  # re-exported: the tests import them from here
    COMPARE_COLORS,
    MESH_FILE,
    load_obj,
    roll_wxyz,
    static_path,
)

__all__ = ["MESH_FILE", "Scene", "load_obj", "roll_wxyz", "static_path"]

_COLORS: dict[str, tuple[int, int, int]] = {
    "fuselage": (150, 160, 172),
    "wings": (132, 143, 156),
    "canards": (132, 143, 156),
    "fin": (140, 150, 162),
    "nozzle": (55, 55, 60),
    "canopy": (40, 60, 95),
    "navlight_left": (220, 30, 30),
    "navlight_right": (30, 180, 60),
}
_GHOST = (40, 160, 255)
_COMMAND = (255, 140, 0)
_DIAL = (150, 150, 150)
_DIAL_RADIUS = 1.45
_DIAL_X = 1.3


class Scene:
    """Aircraft, ghost and command indicator in a viser scene.

    Parameters
    ----------
    server
        The viser server; the scene is shared by all clients.
    """

    def __init__(self, server: viser.ViserServer) -> None:
        scene = server.scene
        scene.set_up_direction("+z")
        # No HDRI: its prefiltering stalls software-rendered browsers for seconds.
        scene.configure_environment_map(None)
        scene.configure_default_lights(enabled=True, cast_shadow=False)
        scene.add_light_hemisphere("/light/sky", sky_color=(235, 240, 255),
                                   ground_color=(120, 110, 100), intensity=1.5,
                                   position=(0.0, 0.0, 10.0))
        scene.add_light_directional("/light/key", intensity=1.5, position=(-6.0, -3.0, 8.0))
        server.initial_camera.position = (-4.4, -1.3, 1.5)
        server.initial_camera.look_at = (0.4, 0.0, 0.1)
        self._add_ground(scene)
        parts = load_obj(static_path(MESH_FILE))
        self.aircraft = scene.add_frame("/aircraft", show_axes=False)
        self.ghost = scene.add_frame("/ghost", show_axes=False)
        for name, (v, f) in parts.items():
            scene.add_mesh_simple(f"/aircraft/{name}", v, f, color=_COLORS.get(name, (150,) * 3),
                                  side="double", flat_shading=name in ("wings", "canards", "fin"),
                                  cast_shadow=False, receive_shadow=False)
            scene.add_mesh_simple(f"/ghost/{name}", v * 1.001, f, color=_GHOST, opacity=0.28,
                                  side="double", cast_shadow=False, receive_shadow=False)
        self.compared: dict[str, viser.FrameHandle] = {}
        for ctrl, color in COMPARE_COLORS.items():
            frame = scene.add_frame(f"/compare/{ctrl}", show_axes=False, visible=False)
            rgb = tuple(int(color[i:i + 2], 16) for i in (1, 3, 5))
            for name in ("fuselage", "wings", "fin"):
                if name in parts:
                    v, f = parts[name]
                    scene.add_mesh_simple(f"/compare/{ctrl}/{name}", v * 0.999, f, color=rgb,
                                          opacity=0.3, side="double", cast_shadow=False,
                                          receive_shadow=False)
            self.compared[ctrl] = frame
        self._compared_last: dict[str, float] = {}
        self._add_dial(scene)
        self.command = scene.add_frame("/command", show_axes=False)
        r = _DIAL_RADIUS
        scene.add_line_segments(
            "/command/line", np.array([[[_DIAL_X, -r, 0.0], [_DIAL_X, r, 0.0]]], np.float32),
            _COMMAND, thickness=0.03)
        self.label = scene.add_label("/command/label", "r = 0°", position=(_DIAL_X, -r - 0.1, 0.0),
                                     anchor="center-left")
        self._last = [math.inf, math.inf, math.inf]

    @staticmethod
    def _add_ground(scene: viser.SceneApi) -> None:
        """A sparse line grid below the aircraft as a horizon reference (cheap to draw)."""
        z, half = -1.3, 4.0
        ticks = np.arange(-half, half + 1e-9, 1.0)
        segs = [[[x, -half, z], [x, half, z]] for x in ticks]
        segs += [[[-half, y, z], [half, y, z]] for y in ticks]
        scene.add_line_segments("/ground", np.asarray(segs, np.float32), (200, 200, 205),
                                thickness=0.01)

    @staticmethod
    def _add_dial(scene: viser.SceneApi) -> None:
        r = _DIAL_RADIUS
        segs = []
        n = 72
        for i in range(n):
            a0, a1 = 2 * math.pi * i / n, 2 * math.pi * (i + 1) / n
            segs.append([[_DIAL_X, r * math.cos(a0), r * math.sin(a0)],
                         [_DIAL_X, r * math.cos(a1), r * math.sin(a1)]])
        for deg in range(-90, 91, 15):
            a = math.radians(deg)
            inner = r - (0.16 if deg % 45 == 0 else 0.08)
            for side in (1.0, -1.0):
                y, z = -side * math.cos(a), -side * math.sin(a)
                segs.append([[_DIAL_X, inner * y, inner * z], [_DIAL_X, r * y, r * z]])
        scene.add_line_segments("/dial", np.asarray(segs, np.float32), _DIAL, thickness=0.012)

    def update(self, phi: float, phi_rm: float, r: float) -> None:
        """Show roll angle ``phi``, reference ``phi_rm`` and command ``r`` (deg).

        Only angles that moved by more than 0.05° are sent.
        """
        for i, (handle, value) in enumerate(((self.aircraft, phi), (self.ghost, phi_rm),
                                             (self.command, r))):
            if math.isfinite(value) and abs(value - self._last[i]) > 0.05:
                handle.wxyz = roll_wxyz(value)
                self._last[i] = value
                if handle is self.command:
                    self.label.text = f"r = {value:.0f}°"

    def set_compared(self, controllers: tuple[str, ...]) -> None:
        """Show the ghosts of ``controllers`` (the compared runs), hide the others."""
        for ctrl, frame in self.compared.items():
            visible = ctrl in controllers
            if frame.visible != visible:
                frame.visible = visible
            if not visible:
                self._compared_last.pop(ctrl, None)

    def update_compared(self, controller: str, phi: float) -> None:
        """Roll the ghost of ``controller``'s compared run to ``phi`` (deg)."""
        frame = self.compared.get(controller)
        last = self._compared_last.get(controller, math.inf)
        if frame is not None and math.isfinite(phi) and abs(phi - last) > 0.05:
            frame.wxyz = roll_wxyz(phi)
            self._compared_last[controller] = phi
