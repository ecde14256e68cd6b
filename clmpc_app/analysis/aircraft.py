"""The aircraft that the dashboard's 3D view and a recording's 3D view show, and its pose.

The mesh is ``static/fighter.obj`` (package ``clmpc_app.static``; axes x forward, y left,
z up). A positive roll angle lowers the right wing: a rotation by +φ about +x. Both views
pose the aircraft with :func:`roll_wxyz` (one angle) or :func:`roll_quaternions` (a column
of angles, for the recording's batches), so the two always agree.
"""

from __future__ import annotations

import math
from importlib import resources
from pathlib import Path

import numpy as np

MESH_FILE = "fighter.obj"

#: Colour of each compared controller, in every chart, legend, table and ghost aircraft (the
#: main run is always blue).
COMPARE_COLORS: dict[str, str] = {
    "clmpc": "#e64980", "clmrac": "#7048e8", "mrac": "#a0522d", "baseline": "#495057",
}


def hex_rgb(color: str) -> tuple[int, int, int]:
    """``"#rrggbb"`` as an (r, g, b) tuple of 0–255 ints."""
    return (int(color[1:3], 16), int(color[3:5], 16), int(color[5:7], 16))


def static_path(name: str) -> Path:
    """Path of a file shipped in ``static/`` (package ``clmpc_app.static``)."""
    try:
        path = Path(str(resources.files("clmpc_app.static") / name))
        if path.is_file():
            return path
    except (ModuleNotFoundError, TypeError):
        pass
    return Path(__file__).resolve().parents[2] / "static" / name


def load_obj(path: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Read the triangles of a Wavefront OBJ file, one entry per ``o`` object.

    Returns
    -------
    dict
        Object name -> (vertices (V, 3) float32, faces (F, 3) uint32, indices local to the
        object).
    """
    verts: list[tuple[float, float, float]] = []
    objects: dict[str, list[tuple[int, int, int]]] = {}
    current = "mesh"
    for line in path.read_text(encoding="utf-8").splitlines():
        parts = line.split()
        if not parts or parts[0].startswith("#"):
            continue
        if parts[0] == "o":
            current = parts[1] if len(parts) > 1 else f"object{len(objects)}"
        elif parts[0] == "v":
            verts.append((float(parts[1]), float(parts[2]), float(parts[3])))
        elif parts[0] == "f":
            idx = [int(p.split("/")[0]) - 1 for p in parts[1:]]
            tris = objects.setdefault(current, [])
            tris.extend((idx[0], idx[i], idx[i + 1]) for i in range(1, len(idx) - 1))
    all_v = np.asarray(verts, dtype=np.float32)
    out = {}
    for name, tris in objects.items():
        faces = np.asarray(tris, dtype=np.int64)
        used, local = np.unique(faces, return_inverse=True)
        out[name] = (all_v[used], local.reshape(-1, 3).astype(np.uint32))
    return out


def roll_wxyz(phi_deg: float) -> tuple[float, float, float, float]:
    """Quaternion (w, x, y, z) of a roll by ``phi_deg`` about +x."""
    half = math.radians(phi_deg) / 2.0
    return (math.cos(half), math.sin(half), 0.0, 0.0)


def roll_quaternions(phi_deg: np.ndarray) -> np.ndarray:
    """``(n, 4)`` float32 quaternions in (x, y, z, w) order (rerun's) of rolls by
    ``phi_deg`` about +x: row i is :func:`roll_wxyz` (``phi_deg[i]``) reordered. A NaN
    angle gives the identity (the aircraft level, as the dashboard keeps its last pose)."""
    half = np.radians(np.nan_to_num(np.asarray(phi_deg, dtype=np.float64), nan=0.0)) / 2.0
    out = np.zeros((len(half), 4), dtype=np.float32)
    out[:, 0] = np.sin(half)
    out[:, 3] = np.cos(half)
    return out
