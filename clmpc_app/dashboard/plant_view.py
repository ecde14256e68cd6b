"""The Plant change folder of the side panel: Plant change (−W*₀), Restore W* and Keep plant
change on Reset (docs/contracts.md, "Dashboard").

The changes go through the :class:`~clmpc_app.dashboard.session.Session` (checked on the
server, applied by the runner at the next step).
"""

from __future__ import annotations

import viser

from ..core.params import ParamError
from ..runner import Runner
from .messages import Messages
from .session import Session, number, plant_change_text


class PlantChangeView:
    """Plant change, Restore W* and Keep plant change on Reset: the plant-change demo.

    Parameters
    ----------
    gui
        Where the two buttons and the checkbox are added (the current container: the
        panel's Plant change folder).
    runner
        Its accepted and running W* are compared with the preset's.
    session
        Changes and restores W*; keeps the checkbox's choice for the next Reset.
    messages
        Where refusals and what was done are said.
    """

    def __init__(self, gui: viser.GuiApi, runner: Runner, session: Session,
                 messages: Messages) -> None:
        self.runner = runner
        self.session = session
        self.messages = messages
        self.perturb = gui.add_button(
            "Plant change (−W*₀)", hint="Set the true constant term W*₀ to minus the "
            "preset's while running: the residual jumps and the supervisor switches back "
            "to adaptive. Pressing it again changes nothing more.")
        self.restore = gui.add_button("Restore W*", hint="Set W* back to the preset's.")
        self.keep_plant = gui.add_checkbox(
            "Keep plant change on Reset", initial_value=session.keep_plant_change,
            hint="Unchecked: Reset (and Play after the end) restores the preset's W*. "
                 "Checked: the next run keeps the changed W*.")
        self.perturb.on_click(lambda e: self.perturb_plant(e.client))
        self.restore.on_click(lambda e: self.restore_plant(e.client))

        @self.keep_plant.on_update
        def _(event: viser.GuiEvent) -> None:
            self.session.keep_plant_change = bool(self.keep_plant.value)

    def perturb_plant(self, client: viser.ClientHandle | None = None) -> bool:
        """The plant-change button: W*₀ = −(the preset's W*₀); True if W* changed.

        Pressed again it changes nothing ("already changed"); Restore W* undoes it.
        """
        session = self.session
        current = tuple(self.runner.params["plant.W"])
        target = session.plant_change_target()
        if current[0] == target[0]:
            self.messages.show("info", f"already changed: W*₀ is {number(current[0])}, minus "
                               f"the preset's {number(session.base['plant.W'][0])} (Restore "
                               "W* undoes it)", client)
            return False
        try:
            session.perturb_plant(target)
        except ParamError as exc:
            self.messages.show("refused", f"refused: {exc}", client)
            return False
        self.messages.show("info", f"plant change: {plant_change_text(current, target)}",
                           client)
        return True

    def restore_plant(self, client: viser.ClientHandle | None = None) -> bool:
        """The Restore W* button: W* = the preset's; True if W* changed."""
        session = self.session
        base = tuple(session.base["plant.W"])
        current = tuple(self.runner.params["plant.W"])
        if current == base and tuple(self.runner.sim_params["plant.W"]) == base:
            self.messages.show("info", "W* is the preset's already", client)
            return False
        try:
            session.restore_plant()
        except ParamError as exc:
            self.messages.show("refused", f"refused: {exc}", client)
            return False
        self.messages.show("info", f"W* restored: {plant_change_text(current, base)}", client)
        return True
