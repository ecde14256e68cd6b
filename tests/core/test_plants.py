"""The shipped plants against independent integrations of their own equations, the
plant-aware parameter spec, and plugins: from a file, from a module, from an entry point.

Each plant's right-hand side is written out here from its source (not from the code under
test) and integrated by scipy's ``solve_ivp``; the plant's RK4 must follow it.
"""

from __future__ import annotations

import math
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from clmpc_app.cli.command import main
from clmpc_app.config import presets
from clmpc_app.core.closed_loop import Simulation, run
from clmpc_app.core.params import ParamError, Params
from clmpc_app.core.plant_loader import ENTRY_POINT_GROUP, available, resolve
from clmpc_app.core.plant_model import PlantError, PlantModel, check_model
from clmpc_app.core.wing_rock import SHIPPED

ROOT = Path(__file__).resolve().parents[2]


def chowdhary_rhs(x1, x2, u):
    """Eqs. (38)–(39) with the paper's W* (sec. 5)."""
    w = (0.8, 6.2314, 2.1918, -0.6245, 0.0095, 0.0214)
    d = (w[0] + w[1] * x1 + w[2] * x2 + w[3] * abs(x1) * x2 + w[4] * abs(x2) * x2
         + w[5] * x1 ** 3)
    return u + d


def elzebda_rhs(x1, x2, u):
    """Elzebda, Nayfeh and Mook 1989 at 25°: ẍ = u + 10⁻³(−18.59521 x₁ + 15.162375 x₂
    − 62.45153 |x₁|x₂ + 9.54708 |x₂|x₂ + 21.45291 x₁³)."""
    return u + 1e-3 * (-18.59521 * x1 + 15.162375 * x2 - 62.45153 * abs(x1) * x2
                       + 9.54708 * abs(x2) * x2 + 21.45291 * x1 ** 3)


def tarn_hsu_rhs(x1, x2, u):
    """Tarn and Hsu 1993: ẍ = −ω²x + μ₁ẋ + b₁x³ + μ₂x²ẋ + b₂xẋ² + u, ω² = −C₁a₁,
    μ₁ = C₁a₂ − C₂, b₁ = C₁a₃, μ₂ = C₁a₄, b₂ = C₁a₅."""
    a1, a2, a3, a4, a5 = -0.05686, 0.03254, 0.07334, -0.35970, 1.46810
    c1, c2 = 0.354, 0.001
    omega2, mu1, b1, mu2, b2 = -c1 * a1, c1 * a2 - c2, c1 * a3, c1 * a4, c1 * a5
    return -omega2 * x1 + mu1 * x2 + b1 * x1 ** 3 + mu2 * x1 ** 2 * x2 + b2 * x1 * x2 ** 2 + u


RHS = {"wing_rock_chowdhary": chowdhary_rhs, "wing_rock_elzebda": elzebda_rhs,
       "wing_rock_tarn_hsu": tarn_hsu_rhs}


@pytest.mark.parametrize("name", sorted(SHIPPED))
@pytest.mark.parametrize(("x0", "u", "t_end"), [((0.4, -0.3), 0.2, 1.0), ((-0.8, 0.6), -0.5, 0.5)])
def test_each_shipped_plant_follows_its_own_equations(name, x0, u, t_end):
    model = resolve(name)
    w = model.w_true
    ref = solve_ivp(lambda t, x: [x[1], RHS[name](x[0], x[1], u)], (0.0, t_end), x0,
                    rtol=1e-11, atol=1e-12)
    x = x0
    dt = 0.01
    for _ in range(round(t_end / dt)):
        x = model.rk4_step(*x, u, w, dt)
    np.testing.assert_allclose(x, ref.y[:, -1], rtol=1e-7, atol=1e-8)
    # and the state moved: the comparison is not of a plant at rest
    assert np.linalg.norm(np.subtract(x, x0)) > 1e-2


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_basis_uncertainty_and_input_gain_agree(name):
    model = resolve(name)
    rng = np.random.default_rng(4)
    w = rng.normal(size=model.m)
    for x1, x2 in rng.uniform(0.1, 1.2, size=(10, 2)) * rng.choice([-1, 1], size=(10, 2)):
        b = np.array(model.basis(x1, x2))
        assert b.shape == (model.m,)
        assert model.uncertainty(x1, x2, model.w_true) == pytest.approx(
            RHS[name](x1, x2, 0.0), rel=1e-12, abs=1e-15)
        h = 1e-6
        fd = (np.array(model.basis(x1, x2 + h)) - np.array(model.basis(x1, x2 - h))) / (2 * h)
        np.testing.assert_allclose(model.basis_dx2(x1, x2), fd, atol=1e-6)
        assert model.input_gain(tuple(w), x1, x2) == pytest.approx(w @ fd, abs=1e-6)


def test_tarn_hsu_weights_from_the_coefficients():
    c1, c2 = 0.354, 0.001
    a = (-0.05686, 0.03254, 0.07334, -0.35970, 1.46810)
    want = (c1 * a[0], c1 * a[1] - c2, c1 * a[3], c1 * a[4], c1 * a[2])
    np.testing.assert_allclose(SHIPPED["wing_rock_tarn_hsu"].w_true, want, rtol=1e-15)
    assert SHIPPED["wing_rock_tarn_hsu"].terms == ("φ", "φ′", "φ²φ′", "φφ′²", "φ³")


def test_every_shipped_plant_cites_its_source():
    docs = (ROOT / "docs" / "plants.md").read_text()
    for name, model in SHIPPED.items():
        assert (model.source and model.__doc__ and "Source" in model.__doc__) or \
            name == "wing_rock_chowdhary"
        assert name in docs
    for year in ("1989", "1993", "2018"):
        assert year in docs


# ---------------------------------------------------------------------- the spec
def test_the_spec_follows_the_plant():
    p = Params({"plant.model": "wing_rock_elzebda"})
    assert len(p["plant.W"]) == len(p["adaptive.w0"]) == 5
    assert p["plant.W"] == SHIPPED["wing_rock_elzebda"].w_true
    assert p["limits.delta_max"] == pytest.approx(1.75 * 180 / math.pi)
    assert p.spec("plant.W").length == 5 and p.spec("limits.p_max").unit == "deg/τ"
    assert Params()["plant.model"] == "wing_rock_chowdhary" and len(Params()["plant.W"]) == 6


def test_a_weight_vector_of_the_wrong_length_names_the_plant():
    with pytest.raises(ParamError, match=r"^plant.W has 6 entries for wing_rock_elzebda, "
                                         r"which has 5 weights on \[φ, φ′"):
        Params({"plant.model": "wing_rock_elzebda", "plant.W": [0.0] * 6})
    with pytest.raises(ParamError, match=r"adaptive\.w0 has 5 entries for wing_rock_chowdhary"):
        Params({"adaptive.w0": [0.0] * 5})
    with pytest.raises(ParamError, match=r"plant.changes\[0\].W: expected a list of 5"):
        Params({"plant.model": "wing_rock_tarn_hsu", "plant.changes": [{"t": 1.0, "W": [0.0] * 6}]})
    with pytest.raises(ParamError, match="stack_size = 4 is below the basis length m = 5"):
        Params({"plant.model": "wing_rock_tarn_hsu", "adaptive.stack_size": 4})


def test_changing_the_plant_takes_its_defaults_but_keeps_what_was_set():
    p = Params({"limits.p_max": 55.0})
    q = p.replace({"plant.model": "wing_rock_tarn_hsu"})
    assert len(q["plant.W"]) == 5 and q["limits.p_max"] == 55.0
    assert q["limits.delta_max"] == pytest.approx(1.75 * 180 / math.pi)
    back = q.replace({"plant.model": "wing_rock_chowdhary"})
    assert back == p


def test_an_unknown_plant_is_one_line():
    with pytest.raises(ParamError) as info:
        Params({"plant.model": "wing_rock_nope"})
    text = str(info.value)
    assert "\n" not in text and "wing_rock_nope" in text and "wing_rock_elzebda" in text


# ---------------------------------------------------------------------- plugins
GOOD = textwrap.dedent('''
    import math
    from clmpc_app.core.plant_model import PlantModel

    class Spring(PlantModel):
        """ẍ = u − k x − c ẋ."""
        title = "a linear spring"
        terms = ("x", "v")
        w_true = (-2.0, -0.5)

        def basis(self, x1, x2):
            return (x1, x2)
''')


def write(tmp_path: Path, name: str, body: str) -> Path:
    path = tmp_path / name
    path.write_text(GOOD + textwrap.dedent(body))
    return path


def test_a_plant_from_a_file(tmp_path):
    path = write(tmp_path, "spring.py", "")
    p = Params({"plant.model": f"{path}:Spring", "adaptive.stack_size": 4})
    assert p.plant.name == f"{path}:Spring" and p["plant.W"] == (-2.0, -0.5)
    result = run(p.replace({"sim.duration": 20.0}))
    assert not result.diverged and "W1" in result.columns and "W2" not in result.columns
    ref = solve_ivp(lambda t, x: [x[1], -2.0 * x[0] - 0.5 * x[1]], (0, 1), [0.3, 0.0],
                    rtol=1e-11, atol=1e-12)
    x = (0.3, 0.0)
    for _ in range(100):
        x = p.plant.rk4_step(*x, 0.0, (-2.0, -0.5), 0.01)
    np.testing.assert_allclose(x, ref.y[:, -1], rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize(("body", "attr", "message"), [
    ("raise RuntimeError('boom at import')\n", "Spring", "importing .*raised RuntimeError: boom"),
    ("", "Nope", "has no Nope"),
    ("class Bad(Spring):\n    w_true = (1.0, 2.0, 3.0)\n", "Bad",
     "W\\* has 3 entries but the basis has 2 terms"),
    ("class Bad(Spring):\n    def basis(self, x1, x2):\n        return (x1, x2, x1)\n", "Bad",
     "basis\\(x\\) has 3 entries but W\\* has 2"),
    ("class Bad(Spring):\n    def basis(self, x1, x2):\n        raise ValueError('no')\n", "Bad",
     "raised ValueError: no"),
    ("class Bad(Spring):\n    def basis(self, x1, x2):\n        return (math.nan, x2)\n", "Bad",
     "is not finite"),
    ("Bad = 3\n", "Bad", "int is not a clmpc_app.core.plant_model.PlantModel"),
    ("from clmpc_app.core.plant_model import Model3D\n"
     "class Bad(Spring):\n    model3d = Model3D(mesh='nope.obj')\n", "Bad",
     "model3d.mesh = 'nope.obj': no such mesh in clmpc_app/static/"),
    ("from clmpc_app.core.plant_model import Model3D\n"
     "class Bad(Spring):\n    model3d = Model3D(mesh='../pyproject.toml')\n", "Bad",
     "expected the file name of an OBJ mesh"),
    ("from clmpc_app.core.plant_model import Model3D\n"
     "class Bad(Spring):\n    model3d = Model3D(axis=(0.0, 0.0, 0.0))\n", "Bad",
     "expected a finite, nonzero vector"),
    ("class Bad(Spring):\n    model3d = 'fighter.obj'\n", "Bad",
     "model3d must be a Model3D or None, got str"),
    ("class Bad:\n    pass\n", "Bad", "the class Bad is not a clmpc_app"),
])
def test_a_broken_plugin_is_one_error_line(tmp_path, body, attr, message):
    path = write(tmp_path, f"p{abs(hash(body)) % 10**8}.py", body)
    with pytest.raises(ParamError, match=message) as info:
        Params({"plant.model": f"{path}:{attr}", "adaptive.stack_size": 4})
    assert "\n" not in str(info.value)


def test_a_plugin_that_fails_during_the_run_stops_it_with_one_line(tmp_path):
    body = ("class Late(Spring):\n"
            "    def basis(self, x1, x2):\n"
            "        if abs(x1) > 0.5:\n"
            "            raise ZeroDivisionError('late')\n"
            "        return (x1, x2)\n")
    path = write(tmp_path, "late.py", body)
    sim = Simulation(Params({"plant.model": f"{path}:Late", "adaptive.stack_size": 4}))
    with pytest.raises(PlantError, match=r"failed at t = \d+\.\d\d s: ZeroDivisionError: late"):
        while not sim.done:
            sim.step()
    assert sim.done


def test_a_plugin_whose_state_becomes_nan_is_one_line(tmp_path):
    body = ("class Nan(Spring):\n"
            "    def rk4_step(self, x1, x2, delta, w, dt):\n"
            "        return (math.nan, x2) if x1 > 0.1 else (x1 + dt * x2, x2 + dt * delta)\n")
    path = write(tmp_path, "nan.py", body)
    sim = Simulation(Params({"plant.model": f"{path}:Nan", "adaptive.stack_size": 4}))
    with pytest.raises(PlantError, match="returned a non-finite state after t = "):
        while not sim.done:
            sim.step()


def test_the_cli_reports_a_broken_plugin_in_one_line(tmp_path):
    path = write(tmp_path, "broken.py", "raise ImportError('missing dependency')\n")
    preset = tmp_path / "x.toml"
    preset.write_text(f'[plant]\nmodel = "{path}:Spring"\n')
    proc = subprocess.run([sys.executable, "-m", "clmpc_app", "run", str(preset)],
                          capture_output=True, text=True, timeout=60, cwd=tmp_path,
                          env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "missing dependency" in lines[0]
    assert "Traceback" not in proc.stderr


def test_a_plant_from_an_installed_entry_point(tmp_path, monkeypatch):
    """A real distribution on sys.path: ``*.dist-info`` with ``entry_points.txt``, found by
    importlib.metadata's own discovery (no mock)."""
    pkg = tmp_path / "clmpc_test_plants"
    pkg.mkdir()
    (pkg / "__init__.py").write_text(GOOD + "\nclass Broken:\n    pass\n")
    info = tmp_path / "clmpc_test_plants-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: clmpc-test-plants\n"
                                   "Version: 1.0\n")
    (info / "entry_points.txt").write_text(
        f"[{ENTRY_POINT_GROUP}]\nspring_ep = clmpc_test_plants:Spring\n"
        "broken_ep = clmpc_test_plants:Broken\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    p = Params({"plant.model": "spring_ep", "adaptive.stack_size": 4})
    assert p.plant.name == "spring_ep" and p["plant.W"] == (-2.0, -0.5)
    listed = {a.name: a for a in available()}
    assert listed["spring_ep"].model is not None
    assert "clmpc-test-plants" in listed["spring_ep"].origin
    assert listed["broken_ep"].model is None and "not a clmpc_app" in listed["broken_ep"].error
    with pytest.raises(ParamError, match="the class Broken is not a"):
        Params({"plant.model": "broken_ep"})
    # the clmpc plants command lists it too, in a process of its own
    proc = subprocess.run([sys.executable, "-m", "clmpc_app", "plants"], capture_output=True,
                          text=True, timeout=60,
                          env={"PYTHONPATH": f"{ROOT}:{tmp_path}", "PATH": "/usr/bin:/bin"})
    assert proc.returncode == 0, proc.stderr
    assert "spring_ep" in proc.stdout and "NOT LOADABLE" in proc.stdout
    assert "wing_rock_tarn_hsu" in proc.stdout


def test_check_model_refuses_a_one_term_basis():
    class One(PlantModel):
        terms = ("x",)
        w_true = (1.0,)

        def basis(self, x1, x2):
            return (x1,)

    with pytest.raises(PlantError, match="at least 2"):
        check_model(One())


def test_params_of_a_file_plant_pickle_by_reference(tmp_path):
    """Sweep workers get Params by pickle: the plant travels as its reference, not its class."""
    import pickle

    path = write(tmp_path, "pickled.py", "")
    p = Params({"plant.model": f"{path}:Spring", "adaptive.stack_size": 4})
    data = pickle.dumps(p)
    assert b"Spring" in data and b"basis" not in data
    q = pickle.loads(data)
    assert q == p and q.plant.name == p.plant.name and q["plant.W"] == (-2.0, -0.5)



def test_a_presets_relative_plugin_path_is_read_next_to_the_preset_file(tmp_path, monkeypatch):
    """``model = "spring.py:Spring"`` in ``folder/p.toml`` is ``folder/spring.py`` wherever
    clmpc runs; a path that is not next to the preset is still read from the cwd."""
    folder = tmp_path / "study"
    folder.mkdir()
    write(folder, "spring.py", "")
    preset = folder / "p.toml"
    preset.write_text('[plant]\nmodel = "spring.py:Spring"\n[adaptive]\nstack_size = 4\n')
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    p = presets.load(str(preset))
    assert p["plant.model"] == f"{(folder / 'spring.py').resolve()}:Spring"
    assert p.plant.terms == ("x", "v")
    assert main(["run", str(preset), "--quiet", "--set", "sim.duration=1"]) == 0
    (elsewhere / "cwd.py").write_text(GOOD)           # not beside the preset: from the cwd
    preset.write_text('[plant]\nmodel = "cwd.py:Spring"\n[adaptive]\nstack_size = 4\n')
    assert presets.load(str(preset))["plant.model"] == "cwd.py:Spring"
    preset.write_text('[plant]\nmodel = "gone.py:Spring"\n')
    with pytest.raises(ParamError, match=r"gone\.py") as info:
        presets.load(str(preset))
    assert "\n" not in str(info.value)


def test_set_takes_a_plugin_reference_unquoted(tmp_path, monkeypatch):
    """``--set plant.model=my_plants/spring.py:Spring`` (as docs/plants.md writes it) works
    without TOML quotes; other keys still refuse what is not a TOML value."""
    (tmp_path / "my_plants").mkdir()
    write(tmp_path / "my_plants", "spring.py", "")
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "m.json"
    assert main(["run", "paper", "--quiet", "--set", "plant.model=my_plants/spring.py:Spring",
                 "--set", "adaptive.stack_size=4", "--set", "sim.duration=1",
                 "--metrics", str(out)]) == 0
    assert out.is_file()
    assert main(["run", "paper", "--quiet", "--set", "controller=my/x.py:Y"]) == 2
