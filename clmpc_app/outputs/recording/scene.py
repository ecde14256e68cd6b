"""The plant's 3D model in a recording: the 3D view the dashboard shows, on the timeline.

Static, logged once when a stream opens (:func:`scene_static`): the plant's mesh (its
:class:`~clmpc_app.core.plant_model.Model3D`'s ``static/`` OBJ file; the fighter
``static/fighter.obj`` for a plant with ``model3d = None``) as an ``rr.Asset3D`` on
:data:`AIRCRAFT`, the same mesh as a translucent ghost on :data:`GHOST` (the reference
model), the command line on :data:`COMMAND` and the roll dial on :data:`DIAL` (both in the
plane perpendicular to the model's axis), with FLU view coordinates on :data:`SCENE`. A
compared run gets its ghost, in that controller's colour, on ``/scene/compare/<controller>``
(:func:`compared_static`).

Per sample: one ``Transform3D`` quaternion row per entity (a rotation about the model's axis
by x₁, its reference x₁_rm, r or the compared run's x₁: the columns ``phi``, ``phi_rm``,
``r``; :func:`~clmpc_app.analysis.aircraft.roll_quaternions`). They are Arrow columns of the
scalars' record batch (:func:`transform_fields`), so they cost one more column each, not an
``rr.log`` per sample. The wing rock (and any plant without a model of its own) is the fighter
rolled about +x, bit for bit as before plants had models.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pyarrow as pa
import rerun as rr

from ...analysis.aircraft import (
    COMPARE_COLORS,
    X_AXIS,
    hex_rgb,
    mesh_bytes,
    roll_quaternions,
    scene_model,
    to_axis,
)
from ...core.plant_loader import DEFAULT_PLANT, resolve
from ...core.plant_model import Model3D, PlantModel
from .layout import SCENE

AIRCRAFT = "/scene/aircraft"
GHOST = "/scene/ghost"
COMMAND = "/scene/command"
DIAL = "/scene/dial"
SCENE_COMPARE = "/scene/compare"

#: Main run: entity -> the :data:`~.layout.FIELDS` angle (deg) it turns by (about the axis).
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


def plant_model3d(plant: PlantModel | Mapping[str, Any] | None) -> Model3D:
    """The model a recording shows for ``plant`` (a plant model, or parameters naming one by
    ``plant.model``; None: the default plant): its ``model3d``, or the fighter rolled about
    +x if it has none (:func:`~clmpc_app.analysis.aircraft.scene_model`)."""
    if plant is None:
        plant = resolve(DEFAULT_PLANT)
    elif not isinstance(plant, PlantModel):
        model = getattr(plant, "plant", None)
        plant = model if isinstance(model, PlantModel) else \
            resolve(plant.get("plant.model", DEFAULT_PLANT))
    return scene_model(plant.model3d)


def _asset(model: Model3D, rgba: tuple[int, int, int, int]) -> rr.Asset3D:
    return rr.Asset3D(contents=mesh_bytes(model.mesh), media_type=rr.MediaType.OBJ,
                      albedo_factor=rgba)


def _dial(axis: Sequence[float]) -> list[np.ndarray]:
    """The dial's circle and ticks (m), built in the y–z plane at x = DIAL_X and turned onto
    ``axis``."""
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
    return [to_axis(s, axis) for s in strips]


@functools.cache
def scene_static(model: Model3D | None = None) -> tuple[tuple[str, Any], ...]:
    """Every static (entity, archetype) pair of the main run's 3D scene (cached per model).

    Parameters
    ----------
    model
        The plant's 3D model (:func:`plant_model3d`); None: the fighter rolled about +x.
    """
    model = scene_model(model)
    r = DIAL_RADIUS
    line = [[DIAL_X, -r, 0.0], [DIAL_X, r, 0.0]]
    command = [line] if model.axis == X_AXIS else [to_axis(np.array(line), model.axis)]
    return (
        (SCENE, rr.ViewCoordinates.FLU),
        (AIRCRAFT, _asset(model, AIRCRAFT_COLOR)),
        (GHOST, _asset(model, GHOST_COLOR)),
        (COMMAND, rr.LineStrips3D(command, colors=[COMMAND_COLOR],
                                  radii=rr.Radius.ui_points(2.5), labels=["command r"],
                                  show_labels=False)),
        (DIAL, rr.LineStrips3D(_dial(model.axis), colors=[DIAL_COLOR],
                               radii=rr.Radius.ui_points(1.0))),
    )


def compared_static(controller: str, model: Model3D | None = None
                    ) -> tuple[tuple[str, Any], ...]:
    """The static ghost of a compared run, in the controller's colour (the plant's mesh;
    None: the fighter)."""
    rgb = hex_rgb(COMPARE_COLORS.get(controller, "#808080"))
    return ((compared_path(controller), _asset(scene_model(model), (*rgb, COMPARE_ALPHA))),)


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


def quaternion_column(phi_deg: np.ndarray, axis: Sequence[float] = X_AXIS) -> pa.ListArray:
    """The rotations by ``phi_deg`` (deg) about ``axis`` (unit, FLU; default +x) as a
    ``Transform3D:quaternion`` column, one per row."""
    quats = roll_quaternions(phi_deg, axis)
    flat = pa.FixedSizeListArray.from_arrays(pa.array(quats.ravel()), type=_QUAT_ITEM)
    return pa.ListArray.from_arrays(_offsets(len(quats)), flat)


def transform_fields(path: str, phi_deg: np.ndarray, axis: Sequence[float] = X_AXIS
                     ) -> tuple[pa.Field, pa.ListArray]:
    """The Arrow field and column of the per-sample rotation of entity ``path`` by
    ``phi_deg`` (deg) about ``axis`` (the plant model's; default +x, the fighter's roll)."""
    col = quaternion_column(phi_deg, axis)
    meta = {**_QUAT_META, b"rerun:entity_path": path.encode()}
    return pa.field(f"{path}:{_QUAT.component}", col.type, metadata=meta), col
