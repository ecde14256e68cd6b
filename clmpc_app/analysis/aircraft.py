"""The model that the dashboard's 3D view and a recording's 3D view show, and its pose.

A plant declares its model as a :class:`~clmpc_app.core.plant_model.Model3D`: an OBJ mesh in
``static/`` (package ``clmpc_app.static``; view axes FLU: x forward, y left, z up) rotated by
x₁ about a unit axis. A plant without one (``model3d = None``) is shown as the wing rock's:
the fighter ``static/fighter.obj`` rolled about +x (:func:`scene_model`, :data:`DEFAULT_MODEL`).
For the fighter a positive roll angle lowers the right wing: a rotation by +φ about +x.

Both views pose the model with :func:`roll_wxyz` (one angle) or :func:`roll_quaternions` (a
column of angles, for the recording's batches) about the model's axis, so the two always
agree; about +x (the default) they give exactly the quaternions of the fighter's roll. The
roll dial and the command line of both views are the x-axis geometry turned by
:func:`align_x` onto the axis (:func:`to_axis`), so the dial lies in the plane perpendicular
to the axis and the command line turns about it. :func:`mesh_path`, :func:`mesh_bytes` and
:func:`load_mesh` read a mesh of ``static/`` by its file name.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..core.plant_model import Model3D, mesh_path, static_path, unit_axis

__all__ = ["COMPARE_COLORS", "DEFAULT_MODEL", "MESH_FILE", "X_AXIS", "align_x", "hex_rgb",
           "load_mesh", "load_obj", "mesh_bytes", "mesh_path", "roll_quaternions", "roll_wxyz",
           "scene_model", "static_path", "to_axis", "unit_axis"]

MESH_FILE = "fighter.obj"

#: The roll axis of the wing rock (and of a plant without a model): +x, forward.
X_AXIS: tuple[float, float, float] = (1.0, 0.0, 0.0)

#: What the 3D views show for a plant with ``model3d = None``: the fighter rolled about +x.
DEFAULT_MODEL = Model3D(mesh=MESH_FILE, axis=X_AXIS, title="delta-wing fighter")

#: Colour of each compared controller, in every chart, legend, table and ghost aircraft (the
#: main run is always blue).
COMPARE_COLORS: dict[str, str] = {
    "clmpc": "#e64980", "clmrac": "#7048e8", "mrac": "#a0522d", "baseline": "#495057",
}


def hex_rgb(color: str) -> tuple[int, int, int]:
    """``"#rrggbb"`` as an (r, g, b) tuple of 0–255 ints."""
    return (int(color[1:3], 16), int(color[3:5], 16), int(color[5:7], 16))


def scene_model(model3d: Model3D | None) -> Model3D:
    """The model the 3D views draw for a plant's ``model3d``: it with its axis as a unit
    tuple of floats (:func:`unit_axis`), or :data:`DEFAULT_MODEL` (the fighter rolled about
    +x) when the plant has none.

    Raises
    ------
    PlantError
        If the axis is not a finite nonzero 3-vector.
    """
    if model3d is None:
        return DEFAULT_MODEL
    axis = unit_axis(model3d.axis)
    if isinstance(model3d.axis, tuple) and axis == model3d.axis \
            and all(type(a) is float for a in model3d.axis):
        return model3d
    return dataclasses.replace(model3d, axis=axis)






@functools.cache
def mesh_bytes(name: str) -> bytes:
    """The bytes of the OBJ mesh ``name`` in ``static/`` (cached; :func:`mesh_path`)."""
    return mesh_path(name).read_bytes()


def load_mesh(name: str) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The parts of the OBJ mesh ``name`` in ``static/`` (:func:`load_obj` of
    :func:`mesh_path`); a mesh without ``o``/``g`` lines is one part, ``"mesh"``."""
    return load_obj(mesh_path(name))


def load_obj(path: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Read the triangles of a Wavefront OBJ file, one entry per ``o`` object or ``g`` group.

    Faces before the first ``o``/``g`` line (all of them, in a file without any) are the part
    ``"mesh"``; a name that comes again adds to its part. Polygons are fanned into triangles;
    negative (relative) vertex indices are resolved.

    Returns
    -------
    dict
        Part name -> (vertices (V, 3) float32, faces (F, 3) uint32, indices local to the
        part), in the file's order, parts without faces left out.
    """
    verts: list[tuple[float, float, float]] = []
    objects: dict[str, list[tuple[int, int, int]]] = {}
    current = "mesh"
    for line in path.read_text(encoding="utf-8").splitlines():
        parts = line.split()
        if not parts or parts[0].startswith("#"):
            continue
        if parts[0] in ("o", "g"):
            current = " ".join(parts[1:]) if len(parts) > 1 else f"object{len(objects)}"
        elif parts[0] == "v":
            verts.append((float(parts[1]), float(parts[2]), float(parts[3])))
        elif parts[0] == "f":
            idx = [int(p.split("/")[0]) for p in parts[1:]]
            idx = [i - 1 if i > 0 else len(verts) + i for i in idx]
            tris = objects.setdefault(current, [])
            tris.extend((idx[0], idx[i], idx[i + 1]) for i in range(1, len(idx) - 1))
    all_v = np.asarray(verts, dtype=np.float32)
    out = {}
    for name, tris in objects.items():
        if not tris:
            continue
        faces = np.asarray(tris, dtype=np.int64)
        used, local = np.unique(faces, return_inverse=True)
        out[name] = (all_v[used], local.reshape(-1, 3).astype(np.uint32))
    return out




def roll_wxyz(phi_deg: float, axis: Sequence[float] = X_AXIS
              ) -> tuple[float, float, float, float]:
    """Quaternion (w, x, y, z) (viser's order) of a rotation by ``phi_deg`` (deg) about
    ``axis`` (unit vector, FLU; default +x, the fighter's roll). A zero axis component gives
    an exact 0.0."""
    a = unit_axis(axis)
    half = math.radians(phi_deg) / 2.0
    s = math.sin(half)
    x, y, z = (c * s if c else 0.0 for c in a)
    return (math.cos(half), x, y, z)


def roll_quaternions(phi_deg: np.ndarray, axis: Sequence[float] = X_AXIS) -> np.ndarray:
    """``(n, 4)`` float32 quaternions in (x, y, z, w) order (rerun's) of rotations by
    ``phi_deg`` (deg) about ``axis`` (unit vector, FLU; default +x, the fighter's roll): row
    i is :func:`roll_wxyz` (``phi_deg[i]``, ``axis``) reordered. A NaN angle gives the
    identity (the model at rest, as the dashboard keeps its last pose)."""
    a = unit_axis(axis)
    half = np.radians(np.nan_to_num(np.asarray(phi_deg, dtype=np.float64), nan=0.0)) / 2.0
    out = np.zeros((len(half), 4), dtype=np.float32)
    s = np.sin(half)
    for i, c in enumerate(a):
        if c:
            out[:, i] = s if c == 1.0 else c * s
    out[:, 3] = np.cos(half)
    return out


def align_x(axis: Sequence[float]) -> np.ndarray:
    """The ``(3, 3)`` rotation of least angle that turns +x onto ``axis`` (unit vector).

    The views build their roll dial and command line about +x and turn them with it, so a
    plant's dial lies in the plane perpendicular to its axis, at the same distance along
    it. +x gives the identity; −x a half turn about +z.
    """
    a = np.asarray(unit_axis(axis), dtype=np.float64)
    c = float(a[0])                                   # cos of the angle between x and a
    if c <= -1.0 + 1e-12:
        return np.diag([-1.0, -1.0, 1.0])
    v = np.array([0.0, -a[2], a[1]])                  # x × a
    k = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + k + k @ k / (1.0 + c)


def to_axis(points: np.ndarray, axis: Sequence[float]) -> np.ndarray:
    """``points`` (…, 3) built about +x, turned by :func:`align_x` onto ``axis``; for +x
    itself the same array, untouched (the wing rock's geometry stays bit-identical)."""
    if unit_axis(axis) == X_AXIS:
        return points
    rot = align_x(axis)
    return np.asarray(points, dtype=np.float64) @ rot.T
