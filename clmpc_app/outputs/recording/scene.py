"""The aircraft in a recording: the 3D view the dashboard shows, on the timeline.

Static, logged once when a stream opens (:func:`scene_static`): the fighter mesh
(``static/fighter.obj``) as an ``rr.Asset3D`` on :data:`AIRCRAFT`, the same mesh as a
translucent ghost on :data:`GHOST` (the reference model), the command line on
:data:`COMMAND` and the roll dial on :data:`DIAL`, with FLU view coordinates on :data:`SCENE`.
A compared run gets its ghost, in that controller's colour, on ``/scene/compare/<controller>``
(:func:`compared_static`).

Per sample: one ``Transform3D`` quaternion row per entity (a roll about +x by φ, φ_rm, r or
the compared run's φ; :func:`~clmpc_app.analysis.aircraft.roll_quaternions`). They are Arrow
columns of the scalars' record batch (:func:`transform_fields`), so they cost one more column
each, not an ``rr.log`` per sample.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np
import pyarrow as pa
import rerun as rr

from ...analysis.aircraft import COMPARE_COLORS, MESH_FILE, hex_rgb, roll_quaternions, static_path
from .layout import SCENE

AIRCRAFT = "/scene/aircraft"
GHOST = "/scene/ghost"
COMMAND = "/scene/command"
DIAL = "/scene/dial"
SCENE_COMPARE = "/scene/compare"

#: Main run: entity -> the :data:`~.layout.FIELDS` angle (deg) it rolls by.
ROLLS: tuple[tuple[str, str], ...] = ((AIRCRAFT, "phi"), (GHOST, "phi_rm"), (COMMAND, "r"))

AIRCRAFT_COLOR = (150, 160, 172, 255)
GHOST_COLOR = (40, 160, 255, 90)
COMMAND_COLOR = (255, 140, 0)
DIAL_COLOR = (150, 150, 150)
DIAL_RADIUS = 1.45
DIAL_X = 1.3
COMPARE_ALPHA = 110


def compared_path(controller: str) -> str:
    """The ghost entity of a compared run."""
    return f"{SCENE_COMPARE}/{controller}"


@functools.cache
def _mesh() -> bytes:
    return static_path(MESH_FILE).read_bytes()


def _asset(rgba: tuple[int, int, int, int]) -> rr.Asset3D:
    return rr.Asset3D(contents=_mesh(), media_type=rr.MediaType.OBJ, albedo_factor=rgba)


def _dial() -> list[np.ndarray]:
    n, r = 72, DIAL_RADIUS
    a = np.linspace(0.0, 2 * math.pi, n + 1)
    circle = np.column_stack((np.full(n + 1, DIAL_X), r * np.cos(a), r * np.sin(a)))
    strips = [circle]
    for deg in range(-90, 91, 15):
        ang = math.radians(deg)
        inner = r - (0.16 if deg % 45 == 0 else 0.08)
        for side in (1.0, -1.0):
            y, z = -side * math.cos(ang), -side * math.sin(ang)
            strips.append(np.array([[DIAL_X, inner * y, inner * z], [DIAL_X, r * y, r * z]]))
    return strips


@functools.cache
def scene_static() -> tuple[tuple[str, Any], ...]:
    """Every static (entity, archetype) pair of the main run's 3D scene (cached)."""
    r = DIAL_RADIUS
    return (
        (SCENE, rr.ViewCoordinates.FLU),
        (AIRCRAFT, _asset(AIRCRAFT_COLOR)),
        (GHOST, _asset(GHOST_COLOR)),
        (COMMAND, rr.LineStrips3D([[[DIAL_X, -r, 0.0], [DIAL_X, r, 0.0]]], colors=[COMMAND_COLOR],
                                  radii=rr.Radius.ui_points(2.5), labels=["command r"],
                                  show_labels=False)),
        (DIAL, rr.LineStrips3D(_dial(), colors=[DIAL_COLOR], radii=rr.Radius.ui_points(1.0))),
    )


def compared_static(controller: str) -> tuple[tuple[str, Any], ...]:
    """The static ghost of a compared run, in the controller's colour."""
    rgb = hex_rgb(COMPARE_COLORS.get(controller, "#808080"))
    return ((compared_path(controller), _asset((*rgb, COMPARE_ALPHA))),)


_QUAT = rr.Transform3D.descriptor_quaternion()
_QUAT_META = {
    b"rerun:kind": b"data",
    b"rerun:archetype": _QUAT.archetype.encode(),
    b"rerun:component": _QUAT.component.encode(),
    b"rerun:component_type": _QUAT.component_type.encode(),
}
_QUAT_ITEM = pa.list_(pa.field("item", pa.float32(), nullable=False), 4)


@functools.lru_cache(maxsize=32)
def _offsets(n: int) -> pa.Array:
    return pa.array(np.arange(n + 1, dtype=np.int32))


def quaternion_column(phi_deg: np.ndarray) -> pa.ListArray:
    """The rolls by ``phi_deg`` as a ``Transform3D:quaternion`` column, one per row."""
    quats = roll_quaternions(phi_deg)
    flat = pa.FixedSizeListArray.from_arrays(pa.array(quats.ravel()), type=_QUAT_ITEM)
    return pa.ListArray.from_arrays(_offsets(len(quats)), flat)


def transform_fields(path: str, phi_deg: np.ndarray) -> tuple[pa.Field, pa.ListArray]:
    """The Arrow field and column of the per-sample roll of entity ``path``."""
    col = quaternion_column(phi_deg)
    meta = {**_QUAT_META, b"rerun:entity_path": path.encode()}
    return pa.field(f"{path}:{_QUAT.component}", col.type, metadata=meta), col
