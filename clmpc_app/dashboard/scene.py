"""The 3D view: the plant's model turning by x₁ (the aircraft rolling by φ for the wing rock),
a ghost at the reference model's x₁_rm, the command r as a line across a dial, and a ghost per
compared run in that controller's colour (hidden unless compared).

The model is the plant's :class:`~clmpc_app.core.plant_model.Model3D`: an OBJ mesh of
``static/`` (axes x forward, y left, z up), its ``o``/``g`` parts drawn as meshes (a mesh
without parts is one), turned by x₁ about the model's unit axis. A plant with
``model3d = None`` shows the fighter ``static/fighter.obj`` rolled about +x
(:func:`~clmpc_app.analysis.aircraft.scene_model`). For the fighter a positive roll angle
lowers the right wing: a rotation by +φ about +x; the camera looks from behind, so a positive
φ turns the aircraft clockwise on screen.

The dial (a circle with ticks every 15°), the command line across it and the initial camera
are built for the +x axis (the dial in the y–z plane at x = ``_DIAL_X``) and turned onto the
model's axis by the rotation of least angle (:func:`~clmpc_app.analysis.aircraft.align_x`):
the dial lies in the plane perpendicular to the axis, and the command line turns about the
same axis as the model, so it stays on the dial. :meth:`Scene.set_model` redraws all of it for
another plant's model.
"""

from __future__ import annotations

import math

import numpy as np
import viser

from ..analysis.aircraft import (  # re-exported: the tests import them from here
    COMPARE_COLORS,
    MESH_FILE,
    hex_rgb,
    load_mesh,
    load_obj,
    roll_wxyz,
    scene_model,
    static_path,
    to_axis,
)
from ..core.plant_model import Model3D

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
#: A part the table above does not name (any part of another plant's mesh).
_PART_COLOR = (150, 160, 172)
_FLAT = ("wings", "canards", "fin")
#: The parts a compared run's ghost shows of the fighter; another mesh's ghost shows all.
_GHOST_PARTS = ("fuselage", "wings", "fin")
_GHOST = (40, 160, 255)
_COMMAND = (255, 140, 0)
_DIAL = (150, 150, 150)
_DIAL_RADIUS = 1.45
_DIAL_X = 1.3
#: The initial camera for the +x axis (m); turned with the dial onto another axis.
_CAMERA = (-4.4, -1.3, 1.5)
_LOOK_AT = (0.4, 0.0, 0.1)


def label_position(axis: tuple[float, float, float]) -> np.ndarray:
    """Where the "r = …°" label sits (m, FLU): above the top of the roll dial, on the view's
    centre line, the dial's x-axis layout turned onto ``axis``."""
    return to_axis(np.array([_DIAL_X, 0.0, _DIAL_RADIUS + 0.12]), axis)


class Scene:
    """The plant's model, its ghosts and the command indicator in a viser scene.

    Parameters
    ----------
    server
        The viser server; the scene is shared by all clients.
    model3d
        The plant's 3D model (``PlantModel.model3d``); None (a plant without one, or not
        given): the fighter rolled about +x.
    """

    def __init__(self, server: viser.ViserServer, model3d: Model3D | None = None) -> None:
        self._server = server
        scene = server.scene
        scene.set_up_direction("+z")
        # No HDRI: its prefiltering stalls software-rendered browsers for seconds.
        scene.configure_environment_map(None)
        scene.configure_default_lights(enabled=True, cast_shadow=False)
        scene.add_light_hemisphere("/light/sky", sky_color=(235, 240, 255),
                                   ground_color=(120, 110, 100), intensity=1.5,
                                   position=(0.0, 0.0, 10.0))
        scene.add_light_directional("/light/key", intensity=1.5, position=(-6.0, -3.0, 8.0))
        self._add_ground(scene)
        self.model = scene_model(model3d)
        self.axis = self.model.axis
        #: The mesh handles of the model, by node name (``/aircraft/<part>``, ``/ghost/…``,
        #: ``/compare/<controller>/…``).
        self.meshes: dict[str, viser.MeshHandle] = {}
        self._nodes: list[viser.SceneNodeHandle] = []
        self._draw()

    def _draw(self) -> None:
        """Add the model's frames, meshes, dial and command line (the pose at rest)."""
        scene, model = self._server.scene, self.model
        self._server.initial_camera.position = tuple(to_axis(np.array(_CAMERA), model.axis))
        self._server.initial_camera.look_at = tuple(to_axis(np.array(_LOOK_AT), model.axis))
        parts = load_mesh(model.mesh)
        self.aircraft = scene.add_frame("/aircraft", show_axes=False)
        self.ghost = scene.add_frame("/ghost", show_axes=False)
        self._nodes = [self.aircraft, self.ghost]
        self.meshes = {}
        for name, (v, f) in parts.items():
            self._mesh(f"/aircraft/{name}", v, f, color=_COLORS.get(name, _PART_COLOR),
                       flat_shading=name in _FLAT)
            self._mesh(f"/ghost/{name}", v * 1.001, f, color=_GHOST, opacity=0.28)
        ghost_parts = [n for n in _GHOST_PARTS if n in parts] or list(parts)
        self.compared: dict[str, viser.FrameHandle] = {}
        for ctrl, color in COMPARE_COLORS.items():
            frame = scene.add_frame(f"/compare/{ctrl}", show_axes=False, visible=False)
            self._nodes.append(frame)
            rgb = hex_rgb(color)
            for name in ghost_parts:
                v, f = parts[name]
                self._mesh(f"/compare/{ctrl}/{name}", v * 0.999, f, color=rgb, opacity=0.3)
            self.compared[ctrl] = frame
        self._compared_last: dict[str, float] = {}
        self._nodes.append(self._add_dial(scene, model.axis))
        self.command = scene.add_frame("/command", show_axes=False)
        self._nodes.append(self.command)
        r = _DIAL_RADIUS
        line = np.array([[[_DIAL_X, -r, 0.0], [_DIAL_X, r, 0.0]]], np.float32)
        scene.add_line_segments("/command/line", to_axis(line, model.axis).astype(np.float32),
                                _COMMAND, thickness=0.03)
        # above the dial's top, not turning with the line: at 1280×720 the 3D view is about
        # 330 px wide and the line's right end lies under the control panel (issue 22, 10)
        self.label = scene.add_label("/command_label", "r = 0°",
                                     position=tuple(label_position(model.axis)),
                                     anchor="bottom-center")
        self._nodes.append(self.label)
        self._last = [math.inf, math.inf, math.inf]

    def _mesh(self, name: str, v: np.ndarray, f: np.ndarray, color: tuple[int, ...],
              opacity: float | None = None, flat_shading: bool = False) -> None:
        self.meshes[name] = self._server.scene.add_mesh_simple(
            name, v, f, color=color, opacity=opacity, side="double", flat_shading=flat_shading,
            cast_shadow=False, receive_shadow=False)

    def set_model(self, model3d: Model3D | None) -> None:
        """Show another plant's model (a preset load to another plant); nothing is redrawn
        if it is the model already shown. The poses restart at rest; the compared ghosts
        shown stay shown."""
        model = scene_model(model3d)
        if model == self.model:
            return
        shown = tuple(ctrl for ctrl, frame in self.compared.items() if frame.visible)
        for node in reversed(self._nodes):      # children go with their frames
            node.remove()
        self.model, self.axis = model, model.axis
        self._draw()
        self.set_compared(shown)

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
    def _add_dial(scene: viser.SceneApi, axis: tuple[float, float, float]
                  ) -> viser.LineSegmentsHandle:
        """The dial: built in the y–z plane at x = ``_DIAL_X`` (m), turned onto ``axis``."""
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
        points = to_axis(np.asarray(segs, np.float32), axis).astype(np.float32)
        return scene.add_line_segments("/dial", points, _DIAL, thickness=0.012)

    def update(self, phi: float, phi_rm: float, r: float) -> None:
        """Show x₁ ``phi``, reference ``phi_rm`` and command ``r`` (deg), each a rotation
        about the model's axis.

        Only angles that moved by more than 0.05° are sent.
        """
        for i, (handle, value) in enumerate(((self.aircraft, phi), (self.ghost, phi_rm),
                                             (self.command, r))):
            if math.isfinite(value) and abs(value - self._last[i]) > 0.05:
                handle.wxyz = roll_wxyz(value, self.axis)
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
        """Turn the ghost of ``controller``'s compared run to x₁ = ``phi`` (deg)."""
        frame = self.compared.get(controller)
        last = self._compared_last.get(controller, math.inf)
        if frame is not None and math.isfinite(phi) and abs(phi - last) > 0.05:
            frame.wxyz = roll_wxyz(phi, self.axis)
            self._compared_last[controller] = phi
