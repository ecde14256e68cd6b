"""A plant plugin that fails during a run pauses the runner with its one-line message; the
thread stays alive and a preset load recovers (what the dashboard shows)."""

from __future__ import annotations

import textwrap

from helpers import wait_for

from clmpc_app.config import presets
from clmpc_app.core.params import Params
from clmpc_app.runner import Runner

LATE = textwrap.dedent('''
    from clmpc_app.core.plant_model import PlantModel

    class Late(PlantModel):
        terms = ("x", "v")
        w_true = (-2.0, -0.5)

        def basis(self, x1, x2):
            if abs(x1) > 0.4:
                raise ZeroDivisionError("late")
            return (x1, x2)
''')


def test_a_failing_plugin_pauses_the_runner_and_a_preset_load_recovers(tmp_path):
    path = tmp_path / "late.py"
    path.write_text(LATE)
    runner = Runner(Params({"plant.model": f"{path}:Late", "adaptive.stack_size": 4})).start()
    try:
        runner.step(3000)
        assert wait_for(lambda: runner.error is not None, 30.0)
        error = runner.error
        assert "ZeroDivisionError: late" in error and "\n" not in error
        assert f"plant {path}:Late failed at t = " in error
        assert runner.alive
        runner.load(presets.load("paper"), reason="recover")
        runner.step(50)
        assert runner.wait_applied(30.0)
        assert wait_for(lambda: runner.error is None and runner.snapshot().t > 0.3, 30.0)
    finally:
        runner.stop()
