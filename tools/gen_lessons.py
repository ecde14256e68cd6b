"""Generate ``docs/lessons/`` from the lesson files, the one source of the lessons' text.

Usage::

    python tools/gen_lessons.py            # rewrite docs/lessons/*.md
    python tools/gen_lessons.py --check    # exit 1 if a committed page is out of date

One page per built-in lesson (``presets/lesson_*.toml``): its title, summary, how to run it,
the parameters its preset changes and every step with its markdown, its ``set`` values and
its checkpoint; plus ``index.md`` listing the lessons and describing the lesson file format.
``tests/config/test_lessons.py`` fails when a committed page differs from :func:`render`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TARGET = ROOT / "docs" / "lessons"

sys.path.insert(0, str(ROOT))

from clmpc_app.config import lessons  # noqa: E402
from clmpc_app.core.params import SPEC_BY_KEY  # noqa: E402

UNTIL_TEXT = {
    "full_rank": "full rank of the history stack (rank 6)",
    "switch_to_mpc": "the switch to MPC",
    "switch_back": "the switch back to adaptive control",
    "plant_change": "the true plant changes",
}

PANEL = """\
## In the dashboard

![The Lesson panel paused at the switch to MPC](lesson_panel.png)

- The simulation plays until the step's checkpoint and pauses on that very sample, the one
  where `clmpc run LESSON` reaches it. **Next** applies the next step's values and plays.
- **Back** replays the previous step from its start: its run is rebuilt at t = 0 and
  fast-forwarded (as fast as possible, each earlier step of that run applied at its
  checkpoint) to where the step begins; then it plays at the speed set before.
- Every browser shows the same step; Next and Back in any of them move all of them.
- Play after a pause goes on past the checkpoint (Next then applies the next step where the
  run is). Reset restarts the run at t = 0 with the current values and keeps the step; Back
  replays a step exactly.
- Choosing another preset in the Preset dropdown closes the lesson; choosing a lesson opens
  it at step 1 (keeping the play state, as any preset load does).
- The **Figures** button ([figures](../figures.md)) downloads the figures of the run on screen.

"""

FORMAT = """\
## The lesson file format

A lesson is a preset (any key of [the parameter reference](../parameters.md) may be set, the
rest are the paper's values) with a `[lesson]` table, in `presets/lesson_NAME.toml` or any
`.toml` file:

```toml
name = "lesson_mine"
description = "One line for the preset list."
controller = "clmpc"

[lesson]
title = "Shown at the top of the Lesson panel"
summary = "A paragraph: what the class will see."

[[lesson.steps]]
text = '''
### Markdown shown while the step plays
What to look at, what the paper says, a question to the class.
'''
until = "full_rank"

[[lesson.steps]]
text = "The next step."
set = { "switch.eps_tol" = 0.05 }   # applied when the step starts
reset = true                        # start again at t = 0 with the values set so far
until = "t >= 30"
```

- `title` and `summary` are required, and at least one step; each step needs `text`.
- `set` values are checked against the parameter spec like any preset value, and applied in
  order: each step runs with everything set so far. A value that can change while running
  is applied live at the next sample (and logged as a parameter change); a value that
  applies on Reset (e.g. `controller`, `adaptive.stack_size`) starts a new run at t = 0, as
  `reset = true` does.
- `until` is where the simulation pauses and the next step is offered: `full_rank` (the
  first sample whose history stack has rank 6), `switch_to_mpc`, `switch_back`,
  `plant_change`, or `t >= SECONDS`. A step without `until` plays to the end of the run, so
  the step after it must start a new run. Within one run the `t >= …` checkpoints must
  increase and lie inside `sim.duration`.
- An invalid file is refused with one `error:` line naming the step and the key, exit
  status 2, like any preset.

`clmpc run LESSON` plays a lesson headless with every step applied at its checkpoint and
prints where each checkpoint was reached; `--metrics` and `--export` describe its last run,
`--record` writes each run of the lesson as a numbered recording (`NAME-run2.rrd`, …), as a
Reset in the dashboard does. `clmpc serve LESSON` opens it in the dashboard's Lesson panel.
"""


def _value(value: object) -> str:
    if isinstance(value, tuple):
        return "[" + ", ".join(_value(v) for v in value) + "]"
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    return str(value)


def _until(step: lessons.Step) -> str:
    if step.until is None:
        return "plays to the end of the run"
    if step.until.kind == "time":
        return f"pauses at t = {step.until.t:g} s"
    return f"pauses at {UNTIL_TEXT[step.until.kind]}"


def _step_head(step: lessons.Step, n: int) -> tuple[str, str]:
    """The step's heading and the rest of its text (a leading ``### X`` becomes the heading)."""
    text = step.text.strip("\n")
    lines = text.splitlines()
    if lines and lines[0].startswith("#"):
        return f"Step {step.number} of {n}: {lines[0].lstrip('#').strip()}", \
            "\n".join(lines[1:]).strip("\n")
    return f"Step {step.number} of {n}", text


def page(lesson: lessons.Lesson) -> str:
    """The page of one lesson."""
    p = lesson.params
    n = len(lesson.steps)
    changed = {k: v for k, v in p.changed().items() if k not in ("name", "description")}
    out = [f"# {lesson.title}", "",
           "<!-- generated by tools/gen_lessons.py from presets/"
           f"{lesson.name}.toml; edit the lesson file, then run the tool -->", "",
           lesson.summary, "",
           f"Run it: `clmpc serve {lesson.name}` (the dashboard's Lesson panel), or headless "
           f"`clmpc run {lesson.name}`. {n} steps.", ""]
    if changed:
        out += ["The lesson's preset changes these values from the paper's:", ""]
        out += [f"- `{k}` = {_value(v)} ({SPEC_BY_KEY[k].label})" for k, v in changed.items()]
        out.append("")
    for step in lesson.steps:
        head, body = _step_head(step, n)
        out += [f"## {head}", ""]
        how = []
        if step.number > 1 and step.reset:
            how.append("starts a new run at t = 0")
        elif step.number > 1 and step.rebuild:
            how.append("starts a new run at t = 0 (a value applied on Reset)")
        if step.set:
            how.append("sets " + ", ".join(f"`{k}` = {_value(v)}" for k, v in step.set.items()))
        how.append(_until(step))
        out += [f"*This step {'; '.join(how)}.*", "", body, ""]
    return "\n".join(out).rstrip("\n") + "\n"


def index(all_lessons: list[lessons.Lesson]) -> str:
    rows = [f"| {i} | [{les.title}]({les.name}.md) | `{les.name}` | {len(les.steps)} |"
            for i, les in enumerate(all_lessons, start=1)]
    return "\n".join([
        "# Lessons", "",
        "<!-- generated by tools/gen_lessons.py from presets/lesson_*.toml -->", "",
        "Guided lessons for a class: each tells the paper's story one step at a time, and the "
        "simulation pauses at the moment that matters (a switch, full rank, a plant change). "
        "Open one with `clmpc serve LESSON` or the Preset dropdown: the Lesson panel under the "
        "transport buttons shows the step's text with Back / Next, and every connected "
        "browser follows the same step. Every number a lesson quotes is checked against a "
        "headless run by `tests/config/test_lessons.py`.", "",
        "| # | lesson | preset | steps |", "|---|---|---|---|", *rows, "",
        PANEL, FORMAT]).rstrip("\n") + "\n"


def render() -> dict[str, str]:
    """File name in docs/lessons/ → text."""
    all_lessons = []
    for name in lessons.builtin_lessons():
        lesson = lessons.load(name)
        assert lesson is not None, name
        all_lessons.append(lesson)
    files = {f"{les.name}.md": page(les) for les in all_lessons}
    files["index.md"] = index(all_lessons)
    return files


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true",
                        help="exit 1 if docs/lessons/ is not the generated text")
    args = parser.parse_args(argv)
    files = render()
    if args.check:
        stale = [n for n, text in files.items()
                 if not (TARGET / n).is_file() or (TARGET / n).read_text(encoding="utf-8")
                 != text]
        extra = [p.name for p in TARGET.glob("*.md") if p.name not in files]
        if stale or extra:
            print(f"docs/lessons/ is out of date: {', '.join(stale + extra)}; run "
                  "python tools/gen_lessons.py", file=sys.stderr)
            return 1
        return 0
    TARGET.mkdir(parents=True, exist_ok=True)
    for old in TARGET.glob("*.md"):
        if old.name not in files:
            old.unlink()
    for name, text in files.items():
        (TARGET / name).write_text(text, encoding="utf-8")
    print(f"wrote {len(files)} pages to {TARGET.relative_to(ROOT)}/")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
