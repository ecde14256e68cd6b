"""What the dashboard does with whole parameter sets and files: presets, the plant-change
demo, saving, where recordings go.

The :class:`~clmpc_app.runner.Runner` only knows parameters; this module knows where they
come from and where files go. Every choice a browser makes is checked here, on the server,
whatever the widget offered: a preset is loaded only if it is one of the listed names
(built-in or saved user presets, never a path), a preset is saved only under a plain name in
the user-preset folder (:func:`clmpc_app.presets.user_dir`), and a recording is written only
into the recordings folder (:func:`recording_target`).
"""

from __future__ import annotations

import re
from pathlib import Path

from .. import presets
from ..core.params import ParamError, Params
from ..runner import Runner

#: A preset name: what the Preset dropdown lists and the save box accepts (whole string).
PRESET_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,63}")


#: Where the Record toggle writes when ``clmpc serve`` was given no ``--record`` file.
DEFAULT_RECORDINGS = "recordings"
#: Longest recording file name (bytes): room for "-runN-M" and the partial suffix within the
#: 255 bytes a file name may have.
MAX_NAME = 160
#: Suffix of the file a recording is written to until it is closed (clmpc_app.recording).
PARTIAL_SUFFIX = ".partial.rrd"


def recording_target(text: str, folder: Path) -> Path:
    """The file a recording typed as ``text`` goes to, confined to ``folder``.

    ``text`` is a file name (``session.rrd``) or a path whose folder is ``folder`` itself.

    Raises
    ------
    ParamError
        If the name does not end in ``.rrd``, names a hidden or partial file or a link, or
        the file would not be directly inside ``folder``.
    """
    name = str(text).strip()
    where = f"recordings are written to {folder} only, as NAME.rrd"
    if not name or len(name) > 4096 or "\0" in name:
        raise ParamError(f"cannot record to {shorten(name)}: {where}")
    path = Path(name).expanduser()
    if not path.is_absolute():
        path = folder / path
    base = path.name
    lower = base.lower()
    if not lower.endswith(".rrd") or lower.endswith(PARTIAL_SUFFIX) or base.startswith(".") \
            or len(base.encode()) > MAX_NAME:
        raise ParamError(f"cannot record to {shorten(name)}: {where}")
    if path.is_symlink() or path.parent.resolve() != folder.resolve():
        raise ParamError(f"cannot record to {shorten(name)}: {where}")
    return folder / base


def shorten(text: str, limit: int = 80) -> str:
    """``repr(text)``, cut to about ``limit`` characters with "…" (for messages)."""
    shown = repr(text)
    return shown if len(shown) <= limit else shown[:limit - 1] + "…"


class Session:
    """Preset loading, the plant-change demo and preset saving for one runner.

    Parameters
    ----------
    runner
        Receives the parameter sets.
    """

    def __init__(self, runner: Runner) -> None:
        self.runner = runner
        self._base = runner.params

    @property
    def base(self) -> Params:
        """The parameters as loaded (the preset's own, before any live change)."""
        return self._base

    @staticmethod
    def preset_names() -> tuple[str, ...]:
        """The presets a browser may load: built-in ones first, then saved user presets."""
        names = dict.fromkeys(presets.builtin_names() + presets.user_names())
        return tuple(n for n in names if PRESET_NAME.fullmatch(n))

    def load_preset(self, name: str) -> Params:
        """Load a listed preset and rebuild at t = 0.

        Raises
        ------
        ParamError
            If ``name`` is not a listed preset (a path never is) or the preset is invalid;
            nothing changes.
        """
        if not isinstance(name, str) or name not in self.preset_names():
            raise ParamError(f"{shorten(str(name))} is not one of the listed presets")
        params = presets.load(name)
        self._base = params
        self.runner.load(params, reason=f"preset '{params['name']}' loaded")
        return params

    def perturb_plant(self, w: tuple[float, ...] | None = None,
                      source: str = "plant change") -> tuple[float, ...]:
        """Change the true weights W* while running; return the new W*.

        Parameters
        ----------
        w
            New W*; by default the one-click demo: flip the sign of the constant term W*₀
            (a trim change), which the switch test detects within a fraction of a second.

        Raises
        ------
        ParamError
            If ``w`` is not a valid W*.
        """
        if w is None:
            current = list(self.runner.sim_params["plant.W"])
            current[0] = -current[0] if current[0] != 0.0 else 0.8
            w = tuple(current)
        self.runner.set_params({"plant.W": tuple(w)}, source)
        return tuple(w)

    def restore_plant(self) -> tuple[float, ...]:
        """Set W* back to the value of the loaded preset."""
        return self.perturb_plant(tuple(self._base["plant.W"]), source="plant restored")

    def save_preset(self, name: str) -> Path:
        """Save the accepted parameters as user preset ``name``; return the file.

        Raises
        ------
        ParamError
            If the name is not a plain preset name or is a built-in's.
        OSError
            If the file cannot be written.
        """
        if not isinstance(name, str) or not PRESET_NAME.fullmatch(name):
            raise ParamError(f"preset name {shorten(str(name))} is not allowed; use 1-64 "
                             "letters, digits, '-' or '_', starting with a letter or digit")
        return presets.save_user(self.runner.params, name)
