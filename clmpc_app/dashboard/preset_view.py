"""The presets of the side panel: the Preset dropdown, the "modified" mark with its diff,
Revert / Revert all and Save preset (docs/contracts.md, "Dashboard").

Loads, reverts and saves go through the :class:`~clmpc_app.dashboard.session.Session`,
which checks them on the server.
"""

from __future__ import annotations

import html
import threading
from pathlib import Path
from typing import Any

import viser

from ..config import presets
from ..core.params import ParamError
from ..runner import Runner, Snapshot
from . import safe_text
from .messages import LEVEL_COLORS, Messages
from .session import Session, change_text, key_name

CURRENT = "(current)"
#: Diff lines shown under the Preset dropdown (the rest are counted).
MAX_DIFF_LINES = 8
NONE_MODIFIED = "(none)"


def modified_html(preset: str, changes: dict[str, tuple[Any, Any]]) -> str:
    """The mark under the Preset dropdown: ``"paper · modified: 2"`` and the diff lines."""
    name = html.escape(preset)
    if not changes:
        return (f'<div style="font-size:0.85em;color:{LEVEL_COLORS["INFO"]}">'
                f'<b>{name}</b> · as loaded</div>')
    lines = [change_text(k, old, new) for k, (old, new) in changes.items()]
    shown = lines[:MAX_DIFF_LINES]
    if len(lines) > MAX_DIFF_LINES:
        shown.append(f"… and {len(lines) - MAX_DIFF_LINES} more")
    diff = "<br>".join(html.escape(line) for line in shown)
    return (f'<div style="font-size:0.85em"><b>{name}</b> · '
            f'<span style="color:{LEVEL_COLORS["WARN"]};font-weight:600">modified: '
            f'{len(lines)}</span></div>'
            f'<div style="font-size:0.8em;color:{LEVEL_COLORS["WARN"]};'
            f'padding:0 0 4px 0">{diff}</div>')


class PresetView:
    """Preset dropdown, "modified" mark, Revert and Save preset: which values the run uses.

    The dropdown, the mark and the Revert controls are added at construction; the Save
    controls by :meth:`add_save_controls`, where the panel puts them (its "Save & record"
    folder).

    Parameters
    ----------
    gui
        Where the dropdown, the mark and the Revert controls are added (the current
        container).
    runner
        Its accepted parameters are compared with the loaded preset's.
    session
        Loads, reverts and saves parameter sets.
    messages
        Where refusals and what was done are said.
    snap
        The run's state when the panel is built (the preset shown).
    """

    #: The preset name and the Save preset button (from :meth:`add_save_controls`).
    save_name: viser.GuiTextHandle
    save_description: viser.GuiTextHandle
    overwrite: viser.GuiCheckboxHandle
    save: viser.GuiButtonHandle

    def __init__(self, gui: viser.GuiApi, runner: Runner, session: Session,
                 messages: Messages, snap: Snapshot) -> None:
        self.runner = runner
        self.session = session
        self.messages = messages
        self._shown: dict[str, Any] = {"base": None, "params": None, "modified": ()}
        self._display_lock = threading.Lock()
        self.preset = gui.add_dropdown("Preset", options=self._preset_options(snap.preset),
                                       initial_value=self._preset_value(snap.preset),
                                       hint="Load a built-in or saved preset (restarts at t = 0).")
        self.modified_mark = gui.add_html(modified_html(session.base["name"], {}))
        self.revert_key = gui.add_dropdown(
            "Modified", options=(NONE_MODIFIED,), initial_value=NONE_MODIFIED, visible=False,
            hint="A value that differs from the loaded preset; Revert sets it back.")
        self.revert_one = gui.add_button(
            "Revert", visible=False, hint="Set the chosen value back to the preset's (a value "
            "marked 'on Reset' is applied on Reset).")
        self.revert_all = gui.add_button(
            "Revert all", visible=False, hint="Set every modified value back to the preset's.")
        self.revert_one.on_click(lambda e: self.revert(self.chosen_key(), e.client))
        self.revert_all.on_click(lambda e: self.revert(None, e.client))

        self.asking: dict[int, viser.GuiModalHandle] = {}

        @self.preset.on_update
        def _(event: viser.GuiEvent) -> None:
            if event.client is not None and self.preset.value != CURRENT:
                self.choose_preset(self.preset.value, event.client)

    def choose_preset(self, name: str, client: viser.ClientHandle) -> bool:
        """A preset chosen in the dropdown: loaded at once, or, with values changed since
        the last load (which the load would drop), only after the user confirms in a
        dialog of their own browser (issue 22, item 14). Returns True if loaded now."""
        changes = self.session.modified()
        if not changes:
            return self.load_preset(name, client)
        self.sync_preset(self.runner.params["name"])     # nothing chosen until confirmed
        self._ask(name, changes, client)
        return False

    def _ask(self, name: str, changes: dict[str, tuple[Any, Any]],
             client: viser.ClientHandle) -> None:
        old = self.asking.pop(client.client_id, None)
        if old is not None:
            old.close()
        lines = [change_text(k, a, b) for k, (a, b) in changes.items()]
        listed = "\n".join(f"- {safe_text.plain(line)}" for line in lines[:MAX_DIFF_LINES])
        more = f"\n- … and {len(lines) - MAX_DIFF_LINES} more" \
            if len(lines) > MAX_DIFF_LINES else ""
        with client.gui.add_modal(f"Load preset '{name}'?") as modal:
            self.asking[client.client_id] = modal
            client.gui.add_markdown(
                f"Loading **{safe_text.plain(name)}** restarts at t = 0 and drops "
                f"{len(lines)} value{'s' if len(lines) != 1 else ''} changed since "
                f"**{safe_text.plain(self.session.base['name'])}** was loaded:\n\n"
                f"{listed}{more}\n\nSave them first (Save & record → Save preset) to "
                "keep them.")
            load = client.gui.add_button(f"Load {name}", color="orange")
            keep = client.gui.add_button("Keep my changes")

        def close() -> None:
            if self.asking.get(client.client_id) is modal:
                del self.asking[client.client_id]
            modal.close()

        def do_load(event: viser.GuiEvent) -> None:
            close()
            self.load_preset(name, client)

        def do_keep(event: viser.GuiEvent) -> None:
            close()
            self.messages.show("info", f"kept your changes; preset '{name}' not loaded",
                               client)

        load.on_click(do_load)
        keep.on_click(do_keep)

    def add_save_controls(self, gui: viser.GuiApi) -> None:
        """Add the preset name and the Save preset button to ``gui``'s current container."""
        self.save_name = gui.add_text("Preset name", initial_value="",
                                      hint="Letters, digits, '-' or '_'; not a built-in.")
        self.save_description = gui.add_text(
            "Description", initial_value="",
            hint="What the saved preset is for (empty: which preset it comes from and what "
                 "was changed).")
        self.overwrite = gui.add_checkbox(
            "Overwrite a saved preset", initial_value=False,
            hint="Allow Save preset to replace a user preset of the same name (otherwise a "
                 "saved preset is never overwritten).")
        self.save = gui.add_button("Save preset", hint="Save the current values as a user "
                                   f"preset in {presets.user_dir()}.")
        self.save.on_click(lambda e: self.save_preset(
            self.save_name.value.strip(), e.client, overwrite=bool(self.overwrite.value),
            description=self.save_description.value))

    def load_preset(self, name: str, client: viser.ClientHandle | None = None) -> bool:
        """Load the listed preset ``name`` (the Preset dropdown); False if refused."""
        try:
            self.session.load_preset(name)
        except (ParamError, OSError) as exc:
            self.messages.show("refused", f"preset not loaded: {exc}", client)
            self.sync_preset(self.runner.params["name"])
            return False
        self.messages.clear()
        self.messages.notify_all(f"Preset '{name}' loaded", "Restarted at t = 0.", "blue")
        self.refresh_modified()
        return True

    def save_preset(self, name: str, client: viser.ClientHandle | None = None,
                    overwrite: bool = False, description: str | None = None) -> Path | None:
        """Save the accepted values as user preset ``name`` (the Save button); a saved user
        preset of that name is replaced only with ``overwrite`` (the Overwrite box).
        ``description``: the Description box (empty: one saying where the values come
        from)."""
        try:
            path = self.session.save_preset(name, overwrite=overwrite,
                                            description=description)
        except (ParamError, OSError) as exc:
            self.messages.show("refused", f"preset not saved: {exc}", client)
            return None
        self.preset.options = self._preset_options(name)
        self.preset.value = name
        self.messages.show("info", f"saved preset '{name}' to {path}", client)
        self.refresh_modified()
        return path

    def revert(self, key: str | None, client: viser.ClientHandle | None = None) -> bool:
        """Revert ``key`` (None: every modified value) to the preset's; False if refused.

        Live values apply at the next step, rebuild-only ones on Reset (the info line lists
        them), as for any change.
        """
        changes = self.session.modified()
        if key is not None and key not in changes:
            self.messages.show("refused", f"{key} is not modified" if key != NONE_MODIFIED
                               else "nothing is modified", client)
            return False
        if not changes:
            self.messages.show("info", "nothing to revert: every value is the preset's",
                               client)
            return False
        keys = tuple(changes) if key is None else (key,)
        try:
            result = self.session.revert(keys)
        except ParamError as exc:
            self.messages.show("refused", f"refused: {exc}; revert the other value first, "
                               "or Revert all", client)
            return False
        done = ", ".join(change_text(k, *reversed(changes[k])) for k in keys)
        later = f"; on Reset: {', '.join(result.on_reset)}" if result.on_reset else ""
        self.messages.show("on_reset" if result.on_reset else "info",
                           f"reverted {done}{later}", client)
        self.refresh_modified()
        return True

    def refresh_modified(self) -> None:
        """Show how the accepted values differ from the loaded preset (the "modified" mark,
        the Revert dropdown); only when either changed."""
        with self._display_lock:
            shown = self._shown
            base, params = self.session.base, self.runner.params
            if base is shown["base"] and params is shown["params"]:
                return
            shown["base"], shown["params"] = base, params
            changes = self.session.modified()
            self.modified_mark.content = modified_html(base["name"], changes)
            keys = tuple(changes)
            if keys == shown["modified"]:
                return
            shown["modified"] = keys
            if keys:
                chosen = self.revert_key.value
                names = tuple(key_name(k) for k in keys)
                self.revert_key.options = names
                self.revert_key.value = chosen if chosen in names else names[0]
            else:
                self.revert_key.options = (NONE_MODIFIED,)
                self.revert_key.value = NONE_MODIFIED
            for handle in (self.revert_key, self.revert_one, self.revert_all):
                handle.visible = bool(keys)

    def chosen_key(self) -> str:
        """The key the Modified dropdown shows (its options read ``"N_p (mpc.horizon)"``)."""
        chosen = str(self.revert_key.value)
        for key in self._shown["modified"]:
            if key_name(key) == chosen:
                return key
        return chosen

    def modified_keys(self) -> tuple[str, ...]:
        """The keys the Revert dropdown offers (empty when nothing is modified)."""
        return tuple(self._shown["modified"])

    def sync_preset(self, name: str) -> None:
        """Show ``name`` in the Preset dropdown."""
        self.preset.options = self._preset_options(name)
        self.preset.value = self._preset_value(name)

    def _preset_options(self, current: str) -> tuple[str, ...]:
        names = self.session.preset_names()
        return names if current in names else (CURRENT, *names)

    def _preset_value(self, current: str) -> str:
        return current if current in self._preset_options(current) else CURRENT
