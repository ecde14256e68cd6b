"""The 3D views draw the plant's own model (issue 25): its mesh from ``static/``, turned by x₁
about its own axis, in the recording and in the dashboard; the wing rock (and a plant
without a model) stays the fighter rolled about +x, bit for bit.

The oracle of every pose is scipy's ``Rotation.from_rotvec(axis · x₁)``. The pendulum is the
plugin of ``examples/custom_plant.py`` (``Model3D("pendulum.obj", axis +y)``), selected as a
preset would: ``plant.model = "examples/custom_plant.py:DampedPendulum"`` from the
repository's folder. Real rerun files (``clmpc run --record``, read back with
:func:`~clmpc_app.outputs.recording.load_recording`) and a real viser server, no mocks.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import viser
from helpers import dashboard_on, free_port, wait_for
from scipy.spatial.transform import Rotation

from clmpc_app.analysis.aircraft import (
    DEFAULT_MODEL,
    align_x,
    load_mesh,
    load_obj,
    mesh_bytes,
    mesh_path,
    roll_quaternions,
    roll_wxyz,
    scene_model,
    static_path,
    to_axis,
)
from clmpc_app.cli.command import main
from clmpc_app.config import presets
from clmpc_app.core.params import Params
from clmpc_app.core.plant_loader import resolve
from clmpc_app.core.plant_model import Model3D, PlantError
from clmpc_app.outputs.recording import load_recording
from clmpc_app.outputs.recording.scene import (
    AIRCRAFT,
    COMMAND,
    DIAL,
    DIAL_RADIUS,
    DIAL_X,
    GHOST,
    plant_model3d,
)

ROOT = Path(__file__).resolve().parents[1]
PENDULUM = "examples/custom_plant.py:DampedPendulum"
Y = (0.0, 1.0, 0.0)


def oracle_xyzw(angles_deg: np.ndarray, axis: tuple[float, float, float]) -> np.ndarray:
    """scipy's quaternions (x, y, z, w) of rotations by ``angles_deg`` about ``axis``, with
    w ≥ 0 (the sign the helpers give for |angle| < 360°)."""
    a = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    q = Rotation.from_rotvec(np.radians(np.asarray(angles_deg))[:, None] * a).as_quat()
    return q * np.where(q[:, 3:] < 0.0, -1.0, 1.0)


def old_roll_quaternions(phi_deg: np.ndarray) -> np.ndarray:
    """The helper as it was before plants had axes (the recordings of the wing rock)."""
    half = np.radians(np.nan_to_num(np.asarray(phi_deg, dtype=np.float64), nan=0.0)) / 2.0
    out = np.zeros((len(half), 4), dtype=np.float32)
    out[:, 0] = np.sin(half)
    out[:, 3] = np.cos(half)
    return out


# ---------------------------------------------------------------- the pose helpers
def test_a_quarter_turn_about_y_takes_x_to_minus_z() -> None:
    w, x, y, z = roll_wxyz(90.0, Y)
    expected = Rotation.from_rotvec([0.0, math.pi / 2, 0.0]).apply([1.0, 0.0, 0.0])
    np.testing.assert_allclose(expected, [0.0, 0.0, -1.0], atol=1e-12)
    np.testing.assert_allclose(Rotation.from_quat([x, y, z, w]).apply([1.0, 0.0, 0.0]),
                               expected, atol=1e-12)
    q = roll_quaternions(np.array([90.0]), Y)
    np.testing.assert_allclose(Rotation.from_quat(q[0]).apply([1.0, 0.0, 0.0]), expected,
                               atol=1e-6)
    # the pendulum hangs along -z: +θ about +y swings the bob towards -x
    np.testing.assert_allclose(Rotation.from_quat(q[0]).apply([0.0, 0.0, -1.0]),
                               [-1.0, 0.0, 0.0], atol=1e-6)


@pytest.mark.parametrize("axis", [(1.0, 0.0, 0.0), Y, (0.0, 0.0, 1.0), (0.0, -1.0, 0.0),
                                  (0.6, 0.0, 0.8), (1.0, 2.0, -2.0)])
def test_the_quaternions_are_scipys_rotation_about_any_axis(axis) -> None:
    angles = np.array([-179.0, -90.0, -33.3, -0.04, 0.0, 12.5, 45.0, 120.0, 179.9])
    np.testing.assert_allclose(roll_quaternions(angles, axis), oracle_xyzw(angles, axis),
                               atol=1e-7)
    for deg, q in zip(angles, oracle_xyzw(angles, axis), strict=True):
        w, x, y, z = roll_wxyz(float(deg), axis)
        np.testing.assert_allclose([x, y, z, w], q, atol=1e-12)
    # the core's declaration (Model3D.quaternion, x₁ in rad) agrees for a unit axis
    unit = tuple(float(c) for c in np.asarray(axis) / np.linalg.norm(axis))
    np.testing.assert_allclose(Model3D(axis=unit).quaternion(math.radians(33.0)),
                               oracle_xyzw(np.array([33.0]), axis)[0], atol=1e-12)


def test_the_default_axis_gives_the_old_quaternions_bit_for_bit() -> None:
    rng = np.random.default_rng(25)
    phi = np.concatenate([rng.uniform(-200.0, 200.0, 500), [0.0, -0.0, np.nan, -1e-9, 90.0]])
    new = roll_quaternions(phi)
    assert new.dtype == np.float32
    assert new.tobytes() == old_roll_quaternions(phi).tobytes()
    assert roll_quaternions(phi, (1.0, 0.0, 0.0)).tobytes() == new.tobytes()
    assert roll_quaternions(phi, (1, 0, 0)).tobytes() == new.tobytes()
    for deg in (-30.0, 0.0, 12.0):
        half = math.radians(deg) / 2.0
        assert roll_wxyz(deg) == (math.cos(half), math.sin(half), 0.0, 0.0)
        assert all(math.copysign(1.0, c) == 1.0 for c in roll_wxyz(deg)[2:])  # no -0.0


def test_a_nan_angle_is_the_rest_pose_about_any_axis() -> None:
    q = roll_quaternions(np.array([np.nan, 10.0]), Y)
    np.testing.assert_array_equal(q[0], [0.0, 0.0, 0.0, 1.0])


def test_the_dial_is_turned_onto_the_axis() -> None:
    for axis in (Y, (0.0, 0.0, 1.0), (-1.0, 0.0, 0.0), (0.6, 0.0, 0.8)):
        rot = align_x(axis)
        np.testing.assert_allclose(rot @ [1.0, 0.0, 0.0], axis, atol=1e-12)
        np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(rot) == pytest.approx(1.0)
    pts = np.array([[1.3, 0.5, -0.2], [1.3, -1.0, 1.0]])
    assert to_axis(pts, (1.0, 0.0, 0.0)) is pts                   # +x: untouched
    turned = to_axis(pts, Y)
    np.testing.assert_allclose(turned[:, 1], 1.3)                 # in the plane y = 1.3
    # turning the x-geometry by r about x, then onto y, is turning it onto y, then by r about y
    r = 37.0
    rx = Rotation.from_rotvec([math.radians(r), 0.0, 0.0]).apply(pts)
    ry = Rotation.from_rotvec([0.0, math.radians(r), 0.0]).apply(turned)
    np.testing.assert_allclose(to_axis(rx, Y), ry, atol=1e-12)


def test_a_mesh_without_groups_is_one_part_and_groups_are_parts(tmp_path: Path) -> None:
    parts = load_mesh("pendulum.obj")
    assert list(parts) == ["mesh"]
    v, f = parts["mesh"]
    assert v.shape == (24, 3) and f.shape == (36, 3) and f.max() < len(v)   # three boxes
    assert v[:, 2].min() < -1.0 and v[:, 2].max() <= 0.06          # hangs along -z
    obj = tmp_path / "two.obj"
    obj.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\ng lid\nf -4 -2 -1\n"
                   "o base\nf 1 3 2\n")
    two = load_obj(obj)
    assert list(two) == ["mesh", "lid", "base"]
    np.testing.assert_array_equal(two["lid"][0], [[0, 0, 0], [0, 1, 0], [0, 0, 1]])
    fighter = load_mesh("fighter.obj")
    assert {"fuselage", "wings", "fin", "canopy"} <= set(fighter)


def test_a_mesh_is_a_file_name_in_static() -> None:
    assert mesh_path("pendulum.obj") == static_path("pendulum.obj")
    assert mesh_bytes("pendulum.obj") == static_path("pendulum.obj").read_bytes()
    for bad in ("../pyproject.toml", "../static/fighter.obj", "sub/fighter.obj",
                "fighter.stl", "missing.obj"):
        with pytest.raises(PlantError, match=r"model3d\.mesh"):
            mesh_path(bad)
    with pytest.raises(PlantError, match=r"model3d\.axis"):
        scene_model(Model3D(axis=(0.0, 0.0, 0.0)))


def test_the_plants_say_which_model_the_views_draw(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(ROOT)
    pendulum = resolve(PENDULUM)
    assert pendulum.model3d == Model3D("pendulum.obj", Y, "pendulum")
    assert plant_model3d({"plant.model": PENDULUM}) == pendulum.model3d
    assert plant_model3d(presets.load("paper")) == DEFAULT_MODEL
    assert scene_model(None) == DEFAULT_MODEL == Model3D()
    assert scene_model(Model3D(axis=[0, 2, 0])).axis == Y          # a list, not unit: unit


# ---------------------------------------------------------------- the recording
@pytest.fixture(scope="module")
def pendulum_recording(tmp_path_factory: pytest.TempPathFactory):
    """``clmpc run paper --set plant.model=…DampedPendulum --compare clmrac --record``, from
    20° (it swings from the start) past the first command step (5 s)."""
    rrd = tmp_path_factory.mktemp("pendulum") / "pendulum.rrd"
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(ROOT)
        assert main(["run", "paper", "--set", f'plant.model="{PENDULUM}"', "--set",
                     "sim.x0=[20.0, 0.0]", "--duration", "6", "--compare", "clmrac",
                     "--record", str(rrd), "--quiet"]) == 0
    return load_recording(rrd)


def test_the_recording_shows_the_pendulum_turning_about_y(pendulum_recording) -> None:
    rec = pendulum_recording
    mesh = static_path("pendulum.obj").read_bytes()
    for entity in (AIRCRAFT, GHOST, "/scene/compare/clmrac"):
        assert bytes(rec.static[entity]["Asset3D:blob"][0]) == mesh
        assert rec.static_rows[entity]["Asset3D:blob"] == 1
    angle = rec.scalars("/roll/angle")
    for entity, column in ((AIRCRAFT, "phi"), (GHOST, "phi_rm"), (COMMAND, "r")):
        steps, quats = rec.transforms(entity)
        np.testing.assert_array_equal(steps, angle.step)
        np.testing.assert_allclose(quats, oracle_xyzw(angle.column(column), Y), atol=2e-7)
    phi = angle.column("phi")
    assert np.ptp(phi) > 5.0 and np.ptp(angle.column("r")) > 5.0, "it moved: else any axis"
    steps, quats = rec.transforms("/scene/compare/clmrac")
    phi_cmp = rec.scalars("/compare/clmrac/roll/angle").column("phi")
    np.testing.assert_allclose(quats, oracle_xyzw(phi_cmp, Y), atol=2e-7)
    # the dial and the command line lie in the plane perpendicular to y, at y = DIAL_X
    strips = [np.asarray(s) for s in rec.static[DIAL]["LineStrips3D:strips"]]
    assert len(strips) == 27
    for s in strips:
        np.testing.assert_allclose(s[:, 1], DIAL_X, atol=1e-6)
        assert np.linalg.norm(s[:, [0, 2]], axis=1).max() == pytest.approx(DIAL_RADIUS)
    command = np.asarray(rec.static[COMMAND]["LineStrips3D:strips"][0])
    np.testing.assert_allclose(command, [[DIAL_RADIUS, DIAL_X, 0.0],
                                         [-DIAL_RADIUS, DIAL_X, 0.0]], atol=1e-6)


def test_the_paper_preset_still_records_the_fighter_rolling_about_x(tmp_path: Path) -> None:
    rrd = tmp_path / "paper.rrd"
    assert main(["run", "paper", "--set", "sim.x0=[20.0, 0.0]", "--duration", "6", "--record",
                 str(rrd), "--quiet"]) == 0
    rec = load_recording(rrd)
    fighter = static_path("fighter.obj").read_bytes()
    for entity in (AIRCRAFT, GHOST):
        assert bytes(rec.static[entity]["Asset3D:blob"][0]) == fighter
    angle = rec.scalars("/roll/angle")
    assert np.ptp(angle.column("phi")) > 5.0 and np.ptp(angle.column("r")) > 5.0
    for entity, column in ((AIRCRAFT, "phi"), (GHOST, "phi_rm"), (COMMAND, "r")):
        _, quats = rec.transforms(entity)
        values = angle.column(column)
        np.testing.assert_array_equal(quats, old_roll_quaternions(values).astype(np.float64))
        np.testing.assert_allclose(quats, oracle_xyzw(values, (1.0, 0.0, 0.0)), atol=2e-7)
    strips = [np.asarray(s) for s in rec.static[DIAL]["LineStrips3D:strips"]]
    for s in strips:
        np.testing.assert_allclose(s[:, 0], DIAL_X, atol=1e-6)      # the y–z plane
    np.testing.assert_allclose(np.asarray(rec.static[COMMAND]["LineStrips3D:strips"][0]),
                               [[DIAL_X, -DIAL_RADIUS, 0.0], [DIAL_X, DIAL_RADIUS, 0.0]],
                               atol=1e-6)


# ---------------------------------------------------------------- the dashboard
@pytest.fixture(scope="module")
def pendulum_dash(tmp_path_factory: pytest.TempPathFactory) -> Iterator:
    """A real viser dashboard on a preset naming the pendulum (no browser needed)."""
    folder = tmp_path_factory.mktemp("pendulum-dash")
    preset = folder / "pendulum.toml"
    preset.write_text(presets.to_toml(
        Params({"name": "pendulum", "plant.model": PENDULUM, "sim.x0": (20.0, 0.0)}),
        only_changed=True))
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(ROOT)
        mp.setenv("CLMPC_PRESET_DIR", str(folder))
        with dashboard_on(str(preset)) as (_, dash):
            yield dash


def test_the_dashboard_draws_the_pendulum_and_turns_it_about_y(pendulum_dash) -> None:
    dash = pendulum_dash
    scene, viser_scene = dash.scene, dash.server.scene
    assert dash.runner.params.plant.model3d.mesh == "pendulum.obj"
    v, f = load_obj(static_path("pendulum.obj"))["mesh"]
    for node in ("/aircraft/mesh", "/ghost/mesh", "/compare/clmrac/mesh"):
        handle = viser_scene.get_handle_by_name(node)
        assert handle is scene.meshes[node]
        np.testing.assert_array_equal(handle.faces, f)
    np.testing.assert_array_equal(scene.meshes["/aircraft/mesh"].vertices, v)
    assert viser_scene.get_handle_by_name("/aircraft/fuselage") is None
    assert sorted(n for n in scene.meshes if n.startswith("/aircraft/")) == ["/aircraft/mesh"]
    dial = viser_scene.get_handle_by_name("/dial")
    np.testing.assert_allclose(dial.points[..., 1], DIAL_X, atol=1e-6)
    runner = dash.runner
    runner.pause()
    runner.step(600)                                     # 6 s: past the step to r = 30°
    assert runner.wait_applied(30.0) and runner.error is None
    assert wait_for(lambda: dash.history.latest is not None and dash.history.latest.t > 5.9,
                    30.0)
    rec = dash.history.latest
    assert abs(rec.phi) > 5.0 and abs(rec.r) > 5.0
    for frame, value in ((scene.aircraft, rec.phi), (scene.ghost, rec.phi_rm),
                         (scene.command, rec.r)):
        x, y, z, w = oracle_xyzw(np.array([value]), Y)[0]
        # the scene sends an angle that moved by more than 0.05°: within 0.05° of the oracle
        assert wait_for(lambda f=frame, q=(w, x, y, z): np.allclose(f.wxyz, q, atol=5e-4),
                        10.0), (frame.wxyz, value)
    scene.update_compared("clmrac", 20.0)
    x, y, z, w = oracle_xyzw(np.array([20.0]), Y)[0]
    np.testing.assert_allclose(scene.compared["clmrac"].wxyz, (w, x, y, z), atol=1e-12)


def test_the_scene_redraws_for_another_plants_model() -> None:
    """:meth:`Scene.set_model` on a real viser server of its own (no UI thread moves it): the
    fighter about x replaces the pendulum, the shown ghost stays shown, and back."""
    from clmpc_app.dashboard.scene import Scene

    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        viser_scene = server.scene
        scene = Scene(server, Model3D("pendulum.obj", Y, "pendulum"))
        old = scene.meshes["/aircraft/mesh"]
        scene.set_compared(("clmrac",))
        scene.set_model(None)
        assert viser_scene.get_handle_by_name("/aircraft/mesh") is None
        assert {"/aircraft/fuselage", "/aircraft/wings", "/compare/clmrac/fin"} <= \
            set(scene.meshes)
        assert "/compare/clmrac/canopy" not in scene.meshes       # the fighter's ghost parts
        assert scene.compared["clmrac"].visible and not scene.compared["mrac"].visible
        scene.update(30.0, 0.0, 0.0)
        assert tuple(scene.aircraft.wxyz) == pytest.approx(roll_wxyz(30.0))
        np.testing.assert_allclose(viser_scene.get_handle_by_name("/dial").points[..., 0],
                                   DIAL_X, atol=1e-6)
        scene.set_model(Model3D())                  # the same model: nothing is redrawn
        assert viser_scene.get_handle_by_name("/aircraft/fuselage") is \
            scene.meshes["/aircraft/fuselage"]
        scene.set_model(Model3D("pendulum.obj", Y, "pendulum"))
        assert scene.meshes["/aircraft/mesh"] is not old
        assert viser_scene.get_handle_by_name("/aircraft/fuselage") is None
        scene.update(30.0, 0.0, 0.0)
        x, y, z, w = oracle_xyzw(np.array([30.0]), Y)[0]
        np.testing.assert_allclose(scene.aircraft.wxyz, (w, x, y, z), atol=1e-12)
    finally:
        server.stop()
