"""Recording overhead on a preset run (default: the paper run) and the size of its ``.rrd``.

Runs, in one process, the simulation alone and the simulation with a :class:`Recorder`
(file, and optionally the live gRPC stream with no viewer attached), a few times each, and
prints a table: wall time of the loop, time spent in the recorder (opening, ``log`` calls
and ``close``, measured directly; "fix" is opening + closing), the overhead ratio recorder /
simulation, µs per sample of the ``log`` calls and the file size. Then the share of the
history-stack inspector (``/learning/rate`` and ``/learning/stack``, a
:class:`~clmpc_app.outputs.recording.learning.LearningLog`): the batches' source matrices built with
and without it, best of ``4 × repeats`` (CPU time, so that a busy machine blurs it less), and
likewise the share of the review entities (:class:`~clmpc_app.outputs.recording.review.RunReview`:
the 3D rolls, the state lanes and the streamed metrics), with the 3D roll columns alone.

Usage::

    python bench/bench_recording.py [--preset paper] [--repeats 3] [--live]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from clmpc_app.config import presets
from clmpc_app.core.closed_loop import Simulation, run
from clmpc_app.core.params import Params
from clmpc_app.core.records import StepRecord
from clmpc_app.outputs.recording import Recorder
from clmpc_app.outputs.recording.batch import SOURCE, scalar_chunks, source_matrix
from clmpc_app.outputs.recording.learning import LearningLog
from clmpc_app.outputs.recording.review import RunReview
from clmpc_app.outputs.recording.scene import ROLLS, transform_fields

TARGET = 0.15


@dataclass(slots=True)
class Sample:
    """One timed run."""

    loop_s: float          # wall time of run() (simulation + on_record calls)
    sim_s: float           # the simulation's own wall_s
    rec_s: float           # time inside the recorder (open + log calls + close)
    samples: int
    size: int = 0
    fixed_s: float = 0.0   # of which opening and closing the recorder


def _timed(fn: Callable[[StepRecord], None], acc: list[float]) -> Callable[[StepRecord], None]:
    clock = time.perf_counter

    def wrapper(rec: StepRecord) -> None:
        t0 = clock()
        fn(rec)
        acc[0] += clock() - t0

    return wrapper


def run_plain(params: Params) -> Sample:
    t0 = time.perf_counter()
    result = run(params)
    loop = time.perf_counter() - t0
    return Sample(loop, result.wall_s, 0.0, len(result.trace))


def run_recorded(params: Params, make: Callable[[], Recorder], path: Path | None) -> Sample:
    acc = [0.0]
    t0 = time.perf_counter()
    recorder = make()
    opened = time.perf_counter() - t0
    t1 = time.perf_counter()
    result = run(params, on_record=_timed(recorder.log, acc))
    loop = time.perf_counter() - t1
    t2 = time.perf_counter()
    recorder.close()
    closed = time.perf_counter() - t2
    size = path.stat().st_size if path is not None else 0
    return Sample(loop, result.wall_s, acc[0] + opened + closed, len(result.trace), size,
                  opened + closed)


def _row(name: str, runs: list[Sample]) -> str:
    loop = statistics.median(s.loop_s for s in runs)
    sim = statistics.median(s.sim_s for s in runs)
    rec = statistics.median(s.rec_s for s in runs)
    n = runs[0].samples
    size = runs[0].size
    fixed = statistics.median(s.fixed_s for s in runs)
    ratio = rec / sim if sim > 0 else float("nan")
    size_txt = f"{size / 2**20:8.2f}" if size else "       –"
    return (f"| {name:<24} | {loop:7.3f} | {sim:7.3f} | {rec:7.3f} | {fixed * 1e3:6.1f} | "
            f"{ratio:6.1%} | {(rec - fixed) / n * 1e6:6.2f} | {size_txt} |")


def learning_share(params: Params, repeats: int, batch: int = 2000) -> tuple[float, float]:
    """Best CPU time (s) of building a run's source matrices without and with the inspector."""
    sim, records = Simulation(params), []
    while not sim.done:
        records.append(sim.step())
    batches = [records[i:i + batch] for i in range(0, len(records), batch)]
    thresholds = {"eps_tol": params["switch.eps_tol"], "eps_back": params["switch.eps_back"]}

    def best(with_learning: bool) -> float:
        times = []
        for _ in range(repeats):
            learning = LearningLog(params) if with_learning else None
            t0 = time.process_time()
            for b in batches:
                source_matrix(b, thresholds, learning)
            times.append(time.process_time() - t0)
        return min(times)

    return best(False), best(True)


def review_share(params: Params, repeats: int,
                 batch: int = 2000) -> tuple[float, float, float]:
    """Best CPU time (s) of turning a run's batches into chunks (not sent): without the
    review entities, with them (3D rolls, state lanes, streamed metrics), and of the 3D roll
    columns alone."""
    sim, records = Simulation(params), []
    while not sim.done:
        records.append(sim.step())
    batches = [records[i:i + batch] for i in range(0, len(records), batch)]
    thresholds = {"eps_tol": params["switch.eps_tol"], "eps_back": params["switch.eps_back"]}
    srcs = [source_matrix(b, thresholds) for b in batches]
    cols = [SOURCE.index(name) for _, name in ROLLS]

    def best(fn: Callable[[], None]) -> float:
        times = []
        for _ in range(repeats):
            t0 = time.process_time()
            fn()
            times.append(time.process_time() - t0)
        return min(times)

    def chunks(review: bool) -> Callable[[], None]:
        def go() -> None:
            rv = RunReview(params) if review else None
            for b in batches:
                scalar_chunks(b, thresholds, review=rv)
        return go

    def rolls() -> None:
        for src in srcs:
            for (path, _), col in zip(ROLLS, cols, strict=True):
                transform_fields(path, src[:, col])

    return best(chunks(False)), best(chunks(True)), best(rolls)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--live", action="store_true", help="also time the live gRPC stream")
    args = ap.parse_args()
    params = presets.load(args.preset)

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.rrd"
        run_recorded(params, lambda: Recorder.to_file(path, params), path)   # warm-up
        plain, rec_file, rec_live = [], [], []
        for _ in range(args.repeats):
            plain.append(run_plain(params))
            rec_file.append(run_recorded(params, lambda: Recorder.to_file(path, params), path))
            if args.live:
                rec_live.append(run_recorded(params, lambda: Recorder.serve_grpc(0, params),
                                             None))

    n = plain[0].samples
    print(f"preset {args.preset}: {n} samples, median of {args.repeats} runs, one process")
    print("| run                      | loop s  | sim s   | rec s   | fix ms | rec/sim| µs/smp |"
          " file MiB |")
    print("|--------------------------|---------|---------|---------|--------|--------|--------|"
          "----------|")
    print(_row("simulation alone", plain))
    print(_row("+ Recorder.to_file", rec_file))
    if rec_live:
        print(_row("+ Recorder.serve_grpc", rec_live))
    sim_alone = statistics.median(s.loop_s for s in plain)
    loop_rec = statistics.median(s.loop_s for s in rec_file)
    rec = statistics.median(s.rec_s for s in rec_file)
    sim = statistics.median(s.sim_s for s in rec_file)
    print(f"\nloop with recording / loop alone: {loop_rec / sim_alone:.3f}; recorder time / "
          f"simulation time: {rec / sim:.1%} (target < {TARGET:.0%})")
    without, with_ = learning_share(params, 4 * args.repeats)
    sim_cpu = min(s.sim_s for s in plain)
    print(f"history-stack inspector (rates, stack rows built, not sent): "
          f"{(with_ - without) * 1e3:.1f} ms, "
          f"{(with_ - without) / n * 1e6:.2f} µs per sample, {(with_ - without) / sim_cpu:.1%} "
          f"of the fastest simulation alone ({sim_cpu:.3f} s wall)")
    base, reviewed, roll = review_share(params, 4 * args.repeats)
    print(f"review entities (3D rolls, state lanes, streamed metrics; chunks built, not sent): "
          f"{(reviewed - base) * 1e3:.1f} ms, {(reviewed - base) / sim_cpu:.1%} of the fastest "
          f"simulation alone; of which the 3D roll columns {roll * 1e3:.1f} ms, "
          f"{roll / n * 1e6:.2f} µs per sample, {roll / sim_cpu:.1%} (issue 23: <= 5 %)")


if __name__ == "__main__":
    main()
