"""The learning summary's and the Stack tab's terms, explained: one table for the page and the
docs.

The dashboard shows :func:`glossary_markdown` in a closed "What these mean" folder under the
learning summary and on the Stack tab; ``docs/glossary.md`` is the same text
(``python -m clmpc_app.dashboard.glossary > docs/glossary.md``, checked by the tests).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Term:
    """One line of the glossary: the term as the page writes it, its meaning, and where the
    paper (or docs/paper-reading.md) says it."""

    term: str
    meaning: str
    source: str


#: The label of the folders that hold the glossary.
GLOSSARY_FOLDER = "What these mean"

GLOSSARY: tuple[Term, ...] = (
    Term("rank", "Rank of Z, the matrix of the stored regressors φ(x_j) (6 basis "
         "elements). Until it is 6 (full rank) a point is stored only if it raises it; at "
         "full rank the stored data excite every weight.", "sec. 5, eq. (10)"),
    Term("σ_min(Z)", "Smallest singular value of Z, on unit-norm columns: how strongly the "
         "stored points excite the weakest direction. A full stack takes a new point only if "
         "that raises σ_min.", "ref. [10] of the paper; docs/paper-reading.md"),
    Term("residual", "RMS over a moving window of Wᵀφ(x_j) − Δ̂_j: what the learned model "
         "still misses of the estimated uncertainty, in rad/s².", "eq. (11)"),
    Term("ε_tol", "Switch threshold, rad/s²: the switch to MPC needs the residual ≤ ε_tol "
         "over a full window (with the test's other conditions).", "eq. (11)"),
    Term("ε_back", "Switch-back threshold, rad/s²: in MPC mode a residual above ε_back "
         "returns to adaptive control (after the dwell time).",
         "docs/paper-reading.md, switch back"),
    Term("‖W − W*‖", "Distance of the learned weights W from the true W* (known in a "
         "simulation only): what learning should drive towards 0.", "eqs. (10), (18)"),
    Term("Γλ_min/p", "Convergence rate the theory predicts for the stored-data term, 1/s: "
         "Γ λ_min(Σ_j φ(x_j)φ(x_j)ᵀ)/p (Γ_Wb in adaptive mode, Γ in MPC mode); the Stack tab "
         "compares it with the observed −d/dt ln‖W − W*‖.", "eq. (10); Lemma 1, eq. (18)"),
)


def _md(text: str) -> str:
    """``text`` for markdown: ``_`` and ``*`` are literal."""
    return text.replace("\\", "\\\\").replace("_", "\\_").replace("*", "\\*")


def glossary_markdown() -> str:
    """The glossary as a markdown list, one term a line."""
    return "\n".join(f"- **{_md(t.term)}**: {_md(t.meaning)} ({_md(t.source)})"
                     for t in GLOSSARY)


def glossary_page() -> str:
    """``docs/glossary.md``."""
    return ("# Glossary: the learning summary and the Stack tab\n\n"
            "What the dashboard's learning summary and Stack tab show, as the page's "
            "\"What these mean\" folders say it (one table: "
            "`clmpc_app/dashboard/glossary.py`).\n\n" + glossary_markdown() + "\n")


if __name__ == "__main__":
    print(glossary_page(), end="")
