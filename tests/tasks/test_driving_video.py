"""GIFs of drivers on the driving tasks, and ``mtasp eval --scripted ... --video``."""

from __future__ import annotations

import json

import numpy as np
from PIL import Image

from mtasp.cli import main
from mtasp.tasks.catalog import make_task
from mtasp.tasks.driving.oracle import OracleDriver
from mtasp.tasks.driving.video import CAPTION_HEIGHT, TEACHER_COLOURS, record_turn, write_gif


class Straight:
    """A stand-in teacher policy: half throttle, straight ahead."""

    version = 0

    def act(self, observation, sigma, rng):
        return np.array([0.5, 0.0], dtype=np.float32)


class FullLock(Straight):
    """A second stand-in teacher: half throttle, steering hard left, so its goal lies elsewhere."""

    def act(self, observation, sigma, rng):
        return np.array([0.5, 0.6], dtype=np.float32)


def test_a_recorded_turn_shows_the_teachers_goals_and_ends_like_the_turn(tmp_path):
    task = make_task("driving-block")
    clip = record_turn(task, OracleDriver(task), seed=11, steps=300, label="block, oracle",
                       teachers=[Straight(), FullLock()], teacher_steps=30, size=120, every=5)
    assert clip.success
    assert 0 < clip.steps <= 300
    assert len(clip.frames) == 1 + (clip.steps - 1) // 5 + 10  # every 5th step, then the held last frame
    first = np.asarray(clip.frames[0])
    assert first.shape == (120 + CAPTION_HEIGHT, 120, 3)
    for colour in TEACHER_COLOURS[:2]:  # each teacher's goal ring, in its own colour
        assert np.all(first == colour, axis=-1).any()
    path = write_gif(clip.frames, tmp_path / "clip.gif")
    with Image.open(path) as gif:
        assert gif.n_frames > 1
        assert gif.size == (120, 120 + CAPTION_HEIGHT)
    task.close()


def test_mtasp_eval_scores_a_scripted_driver_and_draws_it(tmp_path, capsys):
    out, gif = tmp_path / "random.json", tmp_path / "random.gif"
    code = main(["eval", "--scripted", "random", "--task", "driving-block", "--episodes", "2",
                 "--json", str(out), "--video", str(gif), "--video-goals", "1"])
    assert code == 0
    result = json.loads(out.read_text())
    assert result["agent"] == "random"
    assert result["episodes"] == 2
    assert result["student_steps"] == 300
    assert 0.0 <= result["success_rate"] <= 1.0
    assert gif.is_file()


def test_mtasp_eval_needs_a_run_or_a_scripted_driver_with_its_task(capsys):
    assert main(["eval"]) == 2
    assert "give a RUN_DIR" in capsys.readouterr().err
    assert main(["eval", "--scripted", "oracle"]) == 2
    assert "needs --task" in capsys.readouterr().err
    assert main(["eval", "--scripted", "oracle", "--task", "driving-block", "--video", "x.mp4"]) == 2
    assert "GIFs of driving tasks only" in capsys.readouterr().err


def test_mtasp_eval_draws_a_trained_runs_student_and_its_teachers_goals(tmp_path):
    from mtasp.config.algorithm import MTASPConfig
    from mtasp.config.base import load_config
    from mtasp.learning.loop import run_algorithm1

    config = load_config(MTASPConfig, None, [
        "task=driving-block", "curriculum.episodes=1", "curriculum.eval_episodes=1",
        "curriculum.n_teachers=2", "curriculum.goals_per_teacher=1", "curriculum.teacher_steps=15",
        "curriculum.student_steps=15",
        "td3.batch_size=8"])
    run_algorithm1(config, out_dir=tmp_path / "run")
    gif = tmp_path / "student.gif"
    argv = ["eval", str(tmp_path / "run"), "--episodes", "1", "--video", str(gif), "--video-goals", "1"]
    assert main(argv) == 0
    with Image.open(gif) as image:
        image.seek(0)
        first = np.asarray(image.convert("RGB"))
    # The run's teachers' goals are drawn. After one episode both teachers may barely move in
    # 15 steps, so their rings can coincide and the second hides the first: the two-colour
    # case is the stand-in teachers' test above; here the last teacher's ring must show.
    assert np.all(first == TEACHER_COLOURS[1], axis=-1).any()
