"""A recording in its plant's words: the names a reviewer reads in the rerun viewer.

The entity paths and the stored series names are the contract (docs/contracts.md: the export
column names ``phi``, ``p``, ``W0`` …, so scripts find a series by its column); what follows
the plant is what the viewer *shows*:

- the view titles of the default blueprint (:func:`~.layout.blueprint`) name the plant's
  states, symbols and units, its basis length and its terms;
- each time-series view overrides the displayed series names (a blueprint override of
  ``SeriesLines:names``, :func:`display_names`): ``θ``, ``θ_rm``, ``W₂ · |φ|p``, ``W*₂ · |φ|p``
  where the data say ``phi``, ``phi_rm``, ``W2``, ``Wtrue2``;
- the static ``/plant`` document (:func:`plant_document`, tab *Parameters*) says which plant
  ran, its source, its states and which weight multiplies which term.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import rerun as rr

from ...core.plant_model import PlantModel, subscript

#: The static markdown document that describes the run's plant.
PLANT_DOC = "/plant"


@dataclass(frozen=True, slots=True)
class PlantWords:
    """Symbols and units of one plant for titles and legends.

    Attributes
    ----------
    x1, x2
        Symbols of the angle and its rate (``"φ"``, ``"p"``).
    x1_label, x2_label
        Their words (``"roll angle"``).
    x1_unit, x2_unit
        Their display units (``"deg"``, ``"deg/s"``).
    input_unit
        Display unit of δ and ν (``"deg/s²"``).
    time_unit
        The simulator's time unit for this plant (``"s"``, ``"τ"``).
    m
        Basis length.
    terms
        The basis terms φᵢ(x).
    mesh_title
        What the 3D view shows (``"delta-wing fighter"``).
    """

    x1: str
    x2: str
    x1_label: str
    x2_label: str
    x1_unit: str
    x2_unit: str
    input_unit: str
    time_unit: str
    m: int
    terms: tuple[str, ...]
    mesh_title: str

    @classmethod
    def of(cls, plant: PlantModel) -> PlantWords:
        s1, s2 = plant.states
        model = plant.model3d
        return cls(s1.symbol, s2.symbol, s1.label, s2.label, s1.unit, s2.unit,
                   plant.input_unit, plant.time_unit, plant.m, tuple(plant.terms),
                   model.title if model is not None else "delta-wing fighter")

    @property
    def w_range(self) -> str:
        """``W₀…W₅``."""
        return f"W{subscript(0)}…W{subscript(self.m - 1)}"


def display_names(plant: PlantModel) -> dict[str, tuple[str, ...]]:
    """Entity path -> the series names the viewer shows for ``plant`` (the stored names are
    the export columns; these are blueprint overrides)."""
    w = PlantWords.of(plant)
    return {
        "/roll/angle": (w.x1, f"{w.x1}_rm", "r"),
        "/roll/rate": (w.x2, f"{w.x2}_rm"),
        "/roll/rate_limits": (f"{w.x2}_max", f"-{w.x2}_max"),
        "/roll/measured": (f"{w.x1} measured", f"{w.x2} measured"),
        "/weights/W": plant.w_names(),
        "/weights/W_true": plant.w_true_names(),
    }


def _cell(text: str) -> str:
    """``text`` safe inside a markdown table cell and code span."""
    return text.replace("|", "\\|").replace("`", "'").replace("\n", " ")


def plant_document(plant: PlantModel, w_true: Sequence[float] | None = None
                   ) -> rr.TextDocument:
    """The plant of the run as static markdown: name, title, source, states, and the basis
    with each weight's series (``W2`` on ``/weights/W``) and W* (``w_true``, the run's
    ``plant.W``; the plant's default if None)."""
    w_true = plant.w_true if w_true is None else w_true
    s1, s2 = plant.states
    lines = [f"# Plant `{_cell(plant.name)}`", "", _cell(plant.title or ""), ""]
    if plant.source:
        lines += [f"*Source:* {_cell(plant.source)}", ""]
    lines += [f"ẋ₁ = x₂, ẋ₂ = δ + Wᵀφ(x), m = {plant.m} weights; time in {plant.time_unit}.",
              "", "| state | symbol | what | unit | series |", "| --- | --- | --- | --- | --- |",
              f"| x₁ | {_cell(s1.symbol)} | {_cell(s1.label)} | {_cell(s1.unit)} | phi |",
              f"| x₂ | {_cell(s2.symbol)} | {_cell(s2.label)} | {_cell(s2.unit)} | p |", "",
              "| weight | term φᵢ(x) | W* | series |", "| --- | --- | --- | --- |"]
    lines += [f"| W{i} | {_cell(term)} | {w:.6g} | W{i}, Wtrue{i} |"
              for i, (term, w) in enumerate(zip(plant.terms, w_true, strict=True))]
    return rr.TextDocument("\n".join(lines) + "\n", media_type=rr.MediaType.MARKDOWN)
