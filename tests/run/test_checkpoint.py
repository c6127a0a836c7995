"""The trainer's checkpoint in-process: an exact round trip, and damaged input refused by name.

``mtasp train --resume`` on a run folder whose checkpoint or goal dataset is bad must say
which file is wrong and leave every file as it was.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from safetensors.numpy import load_file

from mtasp.commands.train import write_run_files
from mtasp.config.run import load_run_config
from mtasp.learning.learner import MTASPLearner
from mtasp.run.checkpoint import TrainerState, load_checkpoint, save_checkpoint
from mtasp.sdk.model_sync import same_safetensors
from mtasp.tasks.catalog import task_spec
from tests.helpers.services import REPO

TINY = ["td3.batch_size=8", "curriculum.n_teachers=2", "curriculum.student_updates_per_episode=3",
        "curriculum.teacher_updates_per_goal=2", "curriculum.goals_per_teacher=1", "curriculum.episodes=4"]


def _config(overrides: list[str] = ()):
    return load_run_config("fetch-reach-quick", overrides=[*TINY, *overrides])


def _filled_learner(config, seed: int = 0) -> MTASPLearner:
    """A learner whose buffers hold random transitions, after two rounds of updates."""
    spec = task_spec(config.task)
    learner = MTASPLearner(spec, config.algorithm())
    _add_random_transitions(learner, 40, np.random.default_rng(seed))
    learner.update()
    learner.update()
    return learner


def _add_random_transitions(learner: MTASPLearner, count: int, rng: np.random.Generator) -> None:
    for buffer in [agent.buffer for agent in learner.agents.values()] + [learner.demos]:
        batch = {}
        for name in buffer.fields:
            shape, dtype = buffer._data[name].shape[1:], buffer._data[name].dtype
            batch[name] = (rng.random((count, *shape)) < 0.5 if dtype == np.bool_
                           else rng.standard_normal((count, *shape)).astype(dtype))
        buffer.add(batch)


def test_a_checkpoint_restores_weights_optimisers_replay_and_rngs_exactly(tmp_path: Path):
    config = _config()
    original = _filled_learner(config)
    state = TrainerState(episode=2, wall_s=1.5, stats={"trials": 7}, last_eval={"success_rate": 0.5})
    saved = save_checkpoint(tmp_path, original, state, buffer_tail=1000)
    assert saved.exact_replay
    assert saved.bytes > 0
    restored = MTASPLearner(task_spec(config.task), config.algorithm())
    assert not same_safetensors(restored.policy_bytes("student"), original.policy_bytes("student"))
    assert load_checkpoint(tmp_path, restored) == state
    # The next updates of both are the same numbers: same replay samples, noise and Adam moments.
    assert restored.update() == original.update()
    for agent in original.agent_names:
        assert same_safetensors(restored.policy_bytes(agent), original.policy_bytes(agent))
    manifest = json.loads((tmp_path / "checkpoint" / "manifest.json").read_text())
    assert {"rng.safetensors", "state.json", "optimizers/student.safetensors",
            "replay/demonstrations/000000000000-000000000040.safetensors",
            "weights/teacher-1.safetensors"} <= set(manifest["files"])


def test_a_checkpoint_before_any_update_saves_no_optimisers_and_resumes_exactly(tmp_path: Path):
    """A fresh trainer's episode-0 checkpoint builds no optimiser (their first one imports
    torch._dynamo, a second of start-up); resumed from it, the updates are the uninterrupted ones."""
    config = _config()
    original = MTASPLearner(task_spec(config.task), config.algorithm())
    _add_random_transitions(original, 40, np.random.default_rng(0))
    save_checkpoint(tmp_path, original, TrainerState(), buffer_tail=1000)
    assert not any(agent.td3.optimizers_built for agent in original.agents.values())
    document = json.loads((tmp_path / "checkpoint" / "state.json").read_text())
    assert {name: saved["optimizers"] for name, saved in document["agents"].items()} == dict.fromkeys(
        original.agent_names)
    restored = MTASPLearner(task_spec(config.task), config.algorithm(), seed=1)  # other initial weights
    load_checkpoint(tmp_path, restored)
    assert not any(agent.td3.optimizers_built for agent in restored.agents.values())
    for _ in range(2):
        assert restored.update() == original.update()
    for agent in original.agent_names:
        assert same_safetensors(restored.policy_bytes(agent), original.policy_bytes(agent))
    # Once stepped, the optimisers are saved and restored as before.
    save_checkpoint(tmp_path, original, TrainerState(episode=1), buffer_tail=1000)
    document = json.loads((tmp_path / "checkpoint" / "state.json").read_text())
    assert all(saved["optimizers"] is not None for saved in document["agents"].values())


def test_a_bounded_replay_checkpoint_keeps_the_newest_transitions(tmp_path: Path):
    config = _config()
    original = _filled_learner(config)
    saved = save_checkpoint(tmp_path, original, TrainerState(episode=1), buffer_tail=10)
    assert not saved.exact_replay
    restored = MTASPLearner(task_spec(config.task), config.algorithm())
    load_checkpoint(tmp_path, restored)
    for name, agent in original.agents.items():
        kept = restored.agents[name].buffer
        assert len(kept) == 10
        assert kept.added == agent.buffer.added
        newest = agent.buffer.contents()
        for field, values in kept.contents().items():
            np.testing.assert_array_equal(values, newest[field][-10:])


def test_a_new_checkpoint_replaces_the_previous_one_whole(tmp_path: Path):
    config = _config()
    learner = _filled_learner(config)
    save_checkpoint(tmp_path, learner, TrainerState(episode=1), buffer_tail=1000)
    save_checkpoint(tmp_path, learner, TrainerState(episode=2), buffer_tail=1000)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint"]  # no staging or old copy left
    # A crash between the two renames of a swap leaves the previous one aside: it is put back.
    (tmp_path / "checkpoint").rename(tmp_path / ".checkpoint.old")
    restored = MTASPLearner(task_spec(config.task), config.algorithm())
    assert load_checkpoint(tmp_path, restored).episode == 2


def test_a_checkpoint_writes_what_was_added_since_the_last_and_links_the_rest(tmp_path: Path, monkeypatch):
    from mtasp.run import checkpoint

    monkeypatch.setattr(checkpoint, "SEGMENT", 16)
    config = _config(["buffer.capacity=50", "buffer.demo_capacity=50"])
    original = _filled_learner(config)  # 40 transitions in each buffer: segments 0-16, 16-32, 32-40
    first = save_checkpoint(tmp_path, original, TrainerState(episode=1), buffer_tail=1000)
    assert first.written_bytes == first.bytes
    student = tmp_path / "checkpoint" / "replay" / "student"
    full = (student / "000000000016-000000000032.safetensors").stat()
    _add_random_transitions(original, 25, np.random.default_rng(1))  # 65 added: the rings of 50 wrapped
    second = save_checkpoint(tmp_path, original, TrainerState(episode=2), buffer_tail=1000)
    assert [p.stem for p in sorted(student.iterdir())] == [
        "000000000015-000000000016", "000000000016-000000000032", "000000000032-000000000048",
        "000000000048-000000000064", "000000000064-000000000065"]
    assert (student / "000000000016-000000000032.safetensors").stat().st_ino == full.st_ino  # linked
    assert 0 < second.written_bytes < second.bytes
    assert second.exact_replay
    restored = MTASPLearner(task_spec(config.task), config.algorithm())
    load_checkpoint(tmp_path, restored)
    for name, agent in original.agents.items():
        assert restored.agents[name].buffer.position == agent.buffer.position == 15
        np.testing.assert_array_equal(restored.agents[name].buffer.contents()["reward"],
                                      agent.buffer.contents()["reward"])
    assert restored.update() == original.update()  # the wrapped rings sample the same transitions


def test_a_checkpoint_written_before_replay_segments_still_resumes_exactly(tmp_path: Path):
    """``data/checkpoint-format1``: this test's learner, saved by the code of before (one replay file
    per buffer, format 1). It loads into the same buffers and weights, and resumes exactly: saved
    again in segments and loaded, the next update is the same.

    The weights were computed on another machine, whose float rounding may differ in the last bit
    from this one's, so they are compared to this machine's own computation with a tolerance; the
    exact comparison is between two learners on this machine."""
    import shutil

    import torch

    config = _config(["network.hidden_sizes=[8,8]"])
    shutil.copytree(Path(__file__).parent / "data" / "checkpoint-format1", tmp_path / "checkpoint")
    restored = MTASPLearner(task_spec(config.task), config.algorithm())
    assert load_checkpoint(tmp_path, restored) == TrainerState(episode=2, wall_s=1.5)
    original = _filled_learner(config)
    for name, agent in original.agents.items():
        np.testing.assert_array_equal(restored.agents[name].buffer.contents()["vector"],
                                      agent.buffer.contents()["vector"])
        for mine, theirs in zip(restored.agents[name].td3.policy.parameters(), agent.td3.policy.parameters(),
                                strict=True):
            torch.testing.assert_close(mine, theirs, rtol=1e-5, atol=1e-6)
    resaved = tmp_path / "resaved"
    save_checkpoint(resaved, restored, TrainerState(episode=2), buffer_tail=1000)  # now in segments
    again = MTASPLearner(task_spec(config.task), config.algorithm())
    load_checkpoint(resaved, again)
    assert again.update() == restored.update()
    save_checkpoint(tmp_path, restored, TrainerState(episode=3), buffer_tail=1000)
    assert (tmp_path / "checkpoint" / STUDENT_SEGMENT).is_file()


def test_a_checkpoint_from_buffers_that_kept_full_maps_loads_into_pooled_only_ones(tmp_path: Path):
    """A pooling encoder's buffers once kept the full maps beside the pooled ones; a checkpoint of
    then resumes into today's buffers, which keep the pooled maps only: every kept field is back."""
    from mtasp.config import MTASPConfig, load_config
    from mtasp.learning.maps import packed_size
    from tests.learning.toy import ToyTask

    task = ToyTask(with_map=True)
    config = load_config(MTASPConfig, None, ["task=toy-map", "network.map_pool=4", "td3.batch_size=8"])
    then = MTASPLearner(task.spec, config, success_fn=task.is_success)
    buffers = [agent.buffer for agent in then.agents.values()] + [then.demos]
    for buffer in buffers:   # the old layout: the full maps too
        for key in ("map", "next_map"):
            buffer._data[key] = np.zeros((buffer.capacity, packed_size(task.spec)), np.uint8)
    _add_random_transitions(then, 40, np.random.default_rng(3))
    save_checkpoint(tmp_path, then, TrainerState(episode=1), buffer_tail=1000)
    segment = tmp_path / "checkpoint" / STUDENT_SEGMENT
    assert {"map", "next_map", "pooled_map"} <= set(load_file(str(segment)))   # saved the old way

    now = MTASPLearner(task.spec, config, success_fn=task.is_success)
    assert load_checkpoint(tmp_path, now) == TrainerState(episode=1)
    for old, new in zip(buffers, [agent.buffer for agent in now.agents.values()] + [now.demos], strict=True):
        kept = new.contents()
        assert set(kept) == set(old.fields) - {"map", "next_map"}
        for key, values in kept.items():
            np.testing.assert_array_equal(values, old.contents()[key])


# ---------------------------------------------------------------------- bad input, by mtasp train --resume

STUDENT_SEGMENT = "replay/student/000000000000-000000000040.safetensors"


@pytest.fixture
def killed_run(tmp_path: Path) -> Path:
    """A run folder as a killed run leaves it: config, run.json, a checkpoint of episode 1, goals."""
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    config = _config()
    write_run_files(run_dir, config, "r-test")
    save_checkpoint(run_dir, _filled_learner(config), TrainerState(episode=1), buffer_tail=1000)
    return run_dir


def _snapshot(run_dir: Path) -> dict[str, bytes]:
    return {str(p.relative_to(run_dir)): p.read_bytes() for p in sorted(run_dir.rglob("*")) if p.is_file()}


def _resume(run_dir: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mtasp", "train", "--resume", str(run_dir), "--no-progress"],
                          capture_output=True, text=True, cwd=REPO, timeout=120)


def _goal_line(task: str, episode: int) -> str:
    return json.dumps({"episode": episode, "teacher": 0, "trial": "t", "task": task, "valid": True,
                       "reason": "", "student_success": False, "goal": [0.1, 0.2, 0.3],
                       "start_state": ""}) + "\n"


@pytest.mark.parametrize(("damage", "named"), [
    ("flip a byte of a weights file", "checkpoint/weights/student.safetensors"),
    ("truncate the manifest", "checkpoint/manifest.json"),
    ("truncate a replay file", f"checkpoint/{STUDENT_SEGMENT}"),
    ("goals of another task", "goals.jsonl:1"),
])
def test_a_damaged_checkpoint_or_a_foreign_goal_dataset_is_named_and_nothing_changes(killed_run: Path, damage,
                                                                                      named):
    checkpoint = killed_run / "checkpoint"
    if damage == "flip a byte of a weights file":
        path = checkpoint / "weights" / "student.safetensors"
        data = bytearray(path.read_bytes())
        data[-1] ^= 0xFF
        path.write_bytes(bytes(data))
    elif damage == "truncate the manifest":
        path = checkpoint / "manifest.json"
        path.write_bytes(path.read_bytes()[:40])
    elif damage == "truncate a replay file":
        path = checkpoint / STUDENT_SEGMENT
        path.write_bytes(path.read_bytes()[:100])
    else:
        foreign = _goal_line("driving-block", 0) + _goal_line("driving-block", 1)
        (killed_run / "goals.jsonl").write_text(foreign)
    before = _snapshot(killed_run)
    result = _resume(killed_run)
    assert result.returncode == 2, result.stderr
    error = result.stderr.strip().splitlines()[-1]
    assert f"{killed_run}/{named}" in error, result.stderr
    assert "Traceback" not in result.stderr, result.stderr
    assert _snapshot(killed_run) == before
    assert not (killed_run / "logs").exists()  # no service was started
