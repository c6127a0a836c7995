"""Checkpoint cost: a full save (what every save cost before replay segments) against the next one.

A driving-block learner (4 teachers, maps in every transition) whose buffers hold
``--transitions`` each is saved once (everything written: the cost every checkpoint had when
the replay tail was one file per buffer), then ``--added`` more transitions go into each buffer
(about one episode) and it is saved again (the full segments linked, the rest written). Both
saves run in this process, one after the other, on the same disk.

    python benchmarks/checkpoint.py --json FILE
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
from common import write_json

from mtasp.config.run import load_run_config
from mtasp.learning.learner import MTASPLearner
from mtasp.run.checkpoint import TrainerState, save_checkpoint
from mtasp.tasks.catalog import task_spec


def fill(learner: MTASPLearner, count: int, rng: np.random.Generator) -> None:
    """``count`` transitions of random content in every buffer (content does not change the cost)."""
    for buffer in [agent.buffer for agent in learner.agents.values()] + [learner.demos]:
        stored = {name: buffer._data[name] for name in buffer.fields}
        for start in range(0, count, 10_000):
            size = min(10_000, count - start)
            batch = {name: rng.integers(0, 2, (size, *values.shape[1:]), dtype=np.uint8).astype(values.dtype)
                     for name, values in stored.items()}
            buffer.add(batch)


def timed_save(run_dir: Path, learner: MTASPLearner, episode: int, tail: int) -> dict[str, float]:
    report = save_checkpoint(run_dir, learner, TrainerState(episode=episode), tail)
    return {"seconds": report.seconds, "bytes": report.bytes, "written_bytes": report.written_bytes}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--transitions", type=int, default=100_000,
                        help="in each buffer before the first save")
    parser.add_argument("--added", type=int, default=5_000, help="added to each buffer before the second")
    parser.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    args = parser.parse_args()
    config = load_run_config("driving-block")
    learner = MTASPLearner(task_spec(config.task), config.algorithm())
    rng = np.random.default_rng(0)
    fill(learner, args.transitions, rng)
    with tempfile.TemporaryDirectory() as folder:
        run_dir = Path(folder)
        full = timed_save(run_dir, learner, 1, config.checkpoint.buffer_tail)
        fill(learner, args.added, rng)
        next_save = timed_save(run_dir, learner, 2, config.checkpoint.buffer_tail)
    result = {"task": config.task, "transitions_per_buffer": args.transitions,
              "added_per_buffer": args.added, "full": full, "next": next_save,
              "speedup": full["seconds"] / next_save["seconds"]}
    print(f"full save {full['bytes'] / 1e6:.0f} MB in {full['seconds']:.2f} s; the next, {args.added} "
          f"transitions later: {next_save['written_bytes'] / 1e6:.0f} MB written in "
          f"{next_save['seconds']:.2f} s -> {result['speedup']:.1f}x")
    write_json(args.json, result)


if __name__ == "__main__":
    main()
