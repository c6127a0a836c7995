"""Fault injection (issue 15): the faults and inputs users hit, each reproduced with the real processes.

Every test asserts what the user reads (one clear line naming the cause, no traceback, no
hang) and that nothing is lost (the run resumes or carries on with every episode, goal and
model version exactly once). The faults, what the user sees and what is kept are listed in
docs/crash-safety.md.

1. a full disk (a 6 MB tmpfs as the run folder, filled in mid-run) and a removed run folder;
2. ``--overwrite`` of a run that is still going, and of one whose trainer died (stale lock);
3. a ``trainer.py``, ``concurrent.py``, ``mtasp.py`` ... in the working directory;
4. two orchestrators (and two SDK services, two registries) on one port;
5. SIGTERM to ``mtasp train`` (and 11: the stats carry across the resume that follows);
7. non-finite and absurd config values;
8. a ``--run-dir`` that is a file or cannot be made, a ``offline.goals`` that is not a goal dataset;
9. a resume whose checkpoint is gone, whose registry archive is damaged, whose config was edited;
10. the registry's cache bounded by bytes, its archive pruned by a retention option.

(6, a status file that blocks the orchestrator's shutdown, is the named-pipe work of the
Cogment fidelity issue and is tested with it.)
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest

from tests.distributed.test_crash_safety import (
    RUN,
    finish,
    metrics_rows,
    service_pid,
    start,
    wait_for_episodes,
)
from tests.distributed.test_end_to_end import rows
from tests.helpers.cli import assert_one_line_error, cli
from tests.helpers.services import REPO, VENV_BIN, ServiceProcess, free_port, port_open, wait_until

EPISODES, TEACHERS, GOALS = 6, 2, 2  # as RUN (tests/distributed/test_crash_safety.py)
PROMPT_S = 90.0  # a fault must end the run well before launcher.publish_timeout_s (300 s)


def assert_whole(run_dir: Path, episodes: int = EPISODES) -> None:
    """Every episode's metrics row, every goal and every archived model version exactly once."""
    from mtasp.run.goal_dataset import read_goal_dataset

    assert [int(r["episode"]) for r in rows(run_dir / "metrics.csv")] == list(range(1, episodes + 1))
    goals = read_goal_dataset(run_dir)
    assert Counter((g.episode, g.teacher) for g in goals) == {
        (e, k): GOALS for e in range(episodes) for k in range(TEACHERS)}
    run_id = json.loads((run_dir / "run.json").read_text())["run_id"]
    versions = sorted((run_dir / "registry" / f"{run_id}.student").glob("v*.json"))
    archived = [int(json.loads(p.read_text())["user_data"]["episode"]) for p in versions]
    assert archived == list(range(episodes + 1))


# --------------------------------------------------------------------------- 1. I/O errors in the trainer


@pytest.fixture
def small_disk(tmp_path: Path):
    """A 6 MB tmpfs (root only); skipped, saying why, where mounting is refused."""
    mount = tmp_path / "disk"
    mount.mkdir()
    result = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=6m", "tmpfs", str(mount)],
                            capture_output=True, text=True)
    if result.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({result.stderr.strip()}); the removed-folder test covers "
                    "the same path")
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], check=False)


def fill(folder: Path) -> Path:
    """Write zeros into ``folder`` until its file system is full; the filler file."""
    filler = folder / "filler"
    chunk = b"\0" * 65536
    with filler.open("wb") as handle:
        try:
            while True:
                handle.write(chunk)
                handle.flush()
        except OSError:
            pass
    return filler


@pytest.mark.slow
def test_a_full_disk_ends_the_run_at_once_naming_the_cause_and_resume_works(small_disk: Path):
    run_dir = small_disk / "run"
    process = start(*RUN, "--run-dir", str(run_dir))
    wait_for_episodes(process, run_dir, 2)
    filler = fill(small_disk)
    code, stderr = finish(process, PROMPT_S)  # before the fix: a silent wait of publish_timeout_s
    assert code == 3, stderr
    assert "No space left on device" in stderr, stderr
    assert str(run_dir) in stderr, stderr
    assert f"mtasp train --resume {run_dir}" in stderr, stderr
    assert "Traceback" not in stderr, stderr

    filler.unlink()
    code, stderr = finish(start("--resume", str(run_dir), "--no-progress"), 180)
    assert code == 0, stderr
    assert_whole(run_dir)


@pytest.mark.slow
def test_a_removed_run_folder_ends_the_run_at_once_naming_the_path(tmp_path: Path):
    run_dir = tmp_path / "run"
    process = start(*RUN, "--run-dir", str(run_dir))
    wait_for_episodes(process, run_dir, 1)
    # Removed from under the run: moved away in one step (an rm -rf races the services' writes,
    # and they recreate what it has not reached yet).
    run_dir.rename(tmp_path / "moved-away")
    code, stderr = finish(process, PROMPT_S)
    assert code != 0, stderr
    assert "No such file or directory" in stderr, stderr
    assert str(run_dir) in stderr, stderr
    assert "the trainer stopped" in stderr, stderr
    assert "Traceback" not in stderr, stderr


# --------------------------------------------------------------------------- 2. --overwrite of a live run


@pytest.mark.slow
def test_overwrite_refuses_a_live_run_naming_its_trainer_and_takes_over_a_stale_lock(tmp_path: Path):
    run_dir = tmp_path / "run"
    # Long enough to be still going whatever the load: it is killed, not finished.
    first = start(*RUN, "--set", "curriculum.episodes=1000", "--run-dir", str(run_dir))
    wait_for_episodes(first, run_dir, 1)
    trainer = service_pid(run_dir, "datalog")
    refused = subprocess.run([sys.executable, "-m", "mtasp", "train", *RUN, "--run-dir", str(run_dir),
                              "--overwrite"], capture_output=True, text=True, cwd=REPO, timeout=60)
    assert_one_line_error(refused, f"{run_dir} is in use: process {trainer} holds", "--overwrite")
    # Nothing of the first run was touched: it goes on.
    assert first.poll() is None
    assert (run_dir / "config.yaml").is_file()
    wait_for_episodes(first, run_dir, 2)

    # kill -9 of the first run: its trainer dies with it, and its lock file names a dead process.
    first.kill()
    first.communicate()
    wait_until(lambda: not Path(f"/proc/{trainer}").exists() or _zombie(trainer), 30, "the trainer to die")
    left = (run_dir / ".trainer.lock").read_text()
    assert left.strip() == str(trainer), left
    code, stderr = finish(start(*RUN, "--run-dir", str(run_dir), "--overwrite"), 180)
    assert code == 0, stderr
    assert f"was left by process {trainer}, which is no longer running" in stderr, stderr
    assert "taking it over" in stderr
    assert_whole(run_dir)


def _zombie(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as stat:
            return stat.read().split(")")[-1].split()[0] == "Z"
    except FileNotFoundError:
        return True


# --------------------------------------------------------------------------- 3. the working directory


SHADOWS = ("trainer", "environment", "actors", "orchestrator", "mtasp", "concurrent", "grpc", "numpy")


@pytest.mark.slow
def test_modules_in_the_working_directory_replace_nothing(tmp_path: Path):
    marker = tmp_path / "shadowed.txt"
    work = tmp_path / "work"
    work.mkdir()
    for name in SHADOWS:
        (work / f"{name}.py").write_text(
            f"import sys\nopen({str(marker)!r}, 'a').write({name!r} + ' ' + ' '.join(sys.argv) + '\\n')\n"
            "raise SystemExit(99)\n")
    result = subprocess.run([str(VENV_BIN / "mtasp"), "train", *RUN, "--set", "curriculum.episodes=2",
                             "--run-dir", "run"], capture_output=True, text=True, cwd=work, timeout=240)
    assert result.returncode == 0, result.stderr
    assert not marker.exists(), marker.read_text()
    assert len(rows(work / "run" / "metrics.csv")) == 2


def test_every_service_is_started_so_that_the_working_directory_is_not_on_its_path(tmp_path: Path):
    from mtasp.config.run import RunConfig
    from mtasp.stack.processes import Stack

    stack = Stack(RunConfig(), tmp_path, "r1")
    for name in ("model_registry", "orchestrator", "environment", "actors", "datalog"):
        argv = stack._argv(name, 1234)
        assert argv[:3] == [sys.executable, "-P", "-m"], argv
    from mtasp.config.run import CheckpointConfig

    retention = CheckpointConfig(keep_last_versions=3, keep_every_version=10)
    kept = Stack(RunConfig(checkpoint=retention), tmp_path, "r1")
    assert kept._argv("model_registry", 1)[-4:] == ["--archive_keep_last", "3", "--archive_keep_every", "10"]
    compose = (REPO / "docker-compose.yaml").read_text()
    assert "- python\n      - -m" not in compose
    assert '"python", "-m"' not in compose


# --------------------------------------------------------------------------- 4. a port that is taken


def _orchestrator(port: int, log_dir: Path, name: str) -> ServiceProcess:
    status = log_dir / f"{name}.status"
    argv = [str(VENV_BIN / "mtasp"), "services", "orchestrator", f"--lifecycle_port={port}",
            f"--actor_port={port}", f"--status_file={status}"]
    return ServiceProcess(name, argv, log_dir)


def test_two_orchestrators_on_one_port_the_second_is_refused_naming_the_port_and_flag(tmp_path: Path):
    port = free_port()
    first = _orchestrator(port, tmp_path, "first")
    try:
        first.wait_ready(lambda: (tmp_path / "first.status").exists()
                         and (tmp_path / "first.status").read_text().endswith("R"))
        second = _orchestrator(port, tmp_path, "second")
        code = second.wait_exit(60)  # before the fix: it reported ready and shared the port
        log = second.log_text()
        assert code == 2, log
        assert f"cannot serve on 127.0.0.1:{port}: the port is taken" in log, log
        assert "choose another with --lifecycle_port" in log, log
        assert "Traceback" not in log, log
        assert first.alive()
        assert port_open(port)
    finally:
        first.stop()


@pytest.mark.parametrize("service", ["environment", "actors"])
def test_two_sdk_services_on_one_port_the_second_is_refused(tmp_path: Path, service: str):
    port = free_port()
    extra = ["--model-registry", f"grpc://127.0.0.1:{free_port()}"] if service == "actors" else []
    argv = [str(VENV_BIN / "python"), "-P", "-m", f"mtasp.app.{service}", "--port", str(port), *extra]
    first = ServiceProcess(f"{service}-1", argv, tmp_path)
    try:
        first.wait_ready(lambda: port_open(port))
        second = ServiceProcess(f"{service}-2", argv, tmp_path)
        code = second.wait_exit(60)
        log = second.log_text()
        assert code == 2, log
        assert f"cannot serve on 127.0.0.1:{port}: the port is taken" in log, log
        assert "with --port" in log, log
        assert first.alive()
    finally:
        first.stop()


def test_two_registries_on_one_port_the_second_is_refused(tmp_path: Path):
    port = free_port()

    def registry(name: str) -> ServiceProcess:
        argv = [str(VENV_BIN / "mtasp"), "services", "model_registry", "--port", str(port),
                "--archive_dir", str(tmp_path / name)]
        return ServiceProcess(name, argv, tmp_path)

    first = registry("first")
    try:
        first.wait_ready(lambda: port_open(port))
        second = registry("second")
        assert second.wait_exit(60) == 2
        assert f"cannot serve on 127.0.0.1:{port}" in second.log_text()
        assert "--port" in second.log_text()
    finally:
        first.stop()


# --------------------------------------------------------------------------- 5 and 11. SIGTERM, stats


@pytest.mark.slow
def test_sigterm_stops_mtasp_train_cleanly_and_the_resumed_run_carries_the_stats_on(tmp_path: Path):
    run_dir = tmp_path / "run"
    # Started as a script's background job: before the fix its launcher, inheriting an ignored
    # SIGINT, never stopped (the supervisor's SIGINT and its own SIGTERM handler did nothing).
    process = start(*RUN, "--run-dir", str(run_dir), as_background_job=True)
    wait_for_episodes(process, run_dir, 1)
    actors = service_pid(run_dir, "actors")
    os.kill(actors, signal.SIGKILL)  # lost trials, retried: counts the stats must keep
    wait_until(lambda: service_pid(run_dir, "actors") != actors, 60, "the actor service to be restarted")
    wait_for_episodes(process, run_dir, metrics_rows(run_dir) + 1)
    process.send_signal(signal.SIGTERM)
    code, stderr = finish(process, PROMPT_S)
    assert code == 143, stderr  # before the fix: 143 too, but no message, stats, plot or clean stop
    assert "mtasp train: stopped by SIGTERM" in stderr, stderr
    assert f"continue it with: mtasp train --resume {run_dir}" in stderr, stderr
    assert "warning: the datalog service exited" not in stderr, stderr  # stopped, not killed
    assert (run_dir / "plot.png").is_file()
    assert (run_dir / "trainer_stats.json").is_file()
    before = json.loads((run_dir / "launcher_stats.json").read_text())
    assert before["interrupted"], before
    assert before["trials_lost"] >= 1, before
    assert before["sessions"] == 1, before
    trained = json.loads((run_dir / "trainer_stats.json").read_text())
    # The trainer also counts the trials the interrupted launcher hard-terminated.
    assert trained["trials_lost"] >= before["trials_lost"], (trained, before)

    code, stderr = finish(start("--resume", str(run_dir), "--no-progress"), 180)
    assert code == 0, stderr
    after = json.loads((run_dir / "launcher_stats.json").read_text())
    # Before the fix the resumed launcher started from zero: trials_lost 0, its own trials only.
    assert after["sessions"] == 2
    assert not after["interrupted"]
    assert after["trials_lost"] == before["trials_lost"], after
    assert after["lost"] == before["lost"], after
    assert after["trials_started"] > before["trials_started"]
    assert after["wall_s"] > before["wall_s"]
    assert after["episodes"] == EPISODES
    assert json.loads((run_dir / "trainer_stats.json").read_text())["trials_lost"] >= 1
    assert_whole(run_dir)


# --------------------------------------------------------------------------- 7. config values


@pytest.mark.parametrize(("override", "message"), [
    ("td3.actor_lr=.nan", "td3.actor_lr: must be a finite number, got nan"),
    ("seed=100000000000000000000000", "seed: must be in [0, 4294967295], got 100000000000000000000000"),
    ("curriculum.alpha=.nan", "curriculum.alpha: must be a finite number, got nan"),
    ("launcher.trial_timeout_s=.nan", "launcher.trial_timeout_s: must be a finite number, got nan"),
    ("launcher.trial_timeout_s=-.inf", "launcher.trial_timeout_s: must be a finite number, got -inf"),
    ("curriculum.episodes=1000000000000", "curriculum.episodes: must be in [1, 1000000000]"),
])
def test_non_finite_and_absurd_config_values_are_refused_by_key_before_anything_starts(
        tmp_path: Path, capsys, override: str, message: str):
    run_dir = tmp_path / "run"
    result = cli(capsys, "train", "--preset", "fetch-reach-quick", "--set", override,
                 "--run-dir", str(run_dir))
    assert_one_line_error(result, message)
    assert not run_dir.exists()  # nothing was written, nothing started


def test_a_non_finite_value_in_a_resumed_runs_config_is_refused_by_key(tmp_path: Path, capsys):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "config.yaml").write_text("td3:\n  critic_lr: .inf\n")
    (run_dir / "run.json").write_text('{"run_id": "r1"}')
    result = cli(capsys, "train", "--resume", str(run_dir))
    assert_one_line_error(result, "td3.critic_lr: must be a finite number")
    assert not (run_dir / "logs").exists()


# --------------------------------------------------------------------------- 8. bad paths


def test_a_run_dir_that_is_a_file_or_cannot_be_made_is_one_line(tmp_path: Path, capsys):
    a_file = tmp_path / "a-file"
    a_file.write_text("not a folder")
    assert_one_line_error(cli(capsys, "train", "--preset", "fetch-reach-quick", "--run-dir", str(a_file)),
                          f"--run-dir {a_file}: is a file, not a folder")
    assert_one_line_error(cli(capsys, "train", "--preset", "fetch-reach-quick", "--run-dir",
                              str(a_file), "--overwrite"), "is a file, not a folder")
    under = a_file / "run"
    assert_one_line_error(cli(capsys, "train", "--preset", "fetch-reach-quick", "--run-dir", str(under)),
                          f"--run-dir {under}: cannot create or write it")
    assert a_file.read_text() == "not a folder"


@pytest.mark.parametrize("content", [b"\x89PNG\r\n\x1a\n\x00\xff\xfe binary\n", b"hello\nworld\n", b""])
def test_an_offline_goals_that_is_not_a_goal_dataset_is_one_line_before_anything_starts(
        tmp_path: Path, capsys, content: bytes):
    goals = tmp_path / "goals.jsonl"
    goals.write_bytes(content)
    run_dir = tmp_path / "run"
    result = cli(capsys, "train", "--preset", "fetch-reach-quick", "--set", f"offline.goals={goals}",
                 "--run-dir", str(run_dir))
    assert_one_line_error(result, str(goals))
    assert not run_dir.exists()


def test_an_offline_goals_that_does_not_exist_is_one_line(tmp_path: Path, capsys):
    missing = tmp_path / "nowhere" / "goals.jsonl"
    result = cli(capsys, "train", "--preset", "fetch-reach-quick", "--set", f"offline.goals={missing}",
                 "--run-dir", str(tmp_path / "run"))
    assert_one_line_error(result, f"no goal dataset at {missing}")


# --------------------------------------------------------------------------- 9. resume that cannot go on


@pytest.mark.slow
def test_a_resume_that_cannot_go_on_says_why_by_file_or_key_and_changes_nothing(tmp_path: Path):
    run_dir = tmp_path / "run"
    process = start(*RUN, "--run-dir", str(run_dir))
    wait_for_episodes(process, run_dir, 3)
    process.send_signal(signal.SIGTERM)
    assert finish(process, PROMPT_S)[0] == 143
    kept = {name: (run_dir / name).read_bytes() for name in ("metrics.csv", "goals.jsonl", "run.json")}

    def resume() -> subprocess.CompletedProcess:
        argv = [sys.executable, "-m", "mtasp", "train", "--resume", str(run_dir), "--no-progress"]
        return subprocess.run(argv, capture_output=True, text=True, cwd=REPO, timeout=240)

    # An edited config.yaml: before the fix, "No such file ...teacher-2.safetensors".
    config = (run_dir / "config.yaml").read_text()
    (run_dir / "config.yaml").write_text(config.replace("n_teachers: 2", "n_teachers: 3"))
    assert_one_line_error(resume(), "was edited since the checkpoint (curriculum.n_teachers: 2 in the "
                                    "checkpoint, 3 now)", "put the value back")
    (run_dir / "config.yaml").write_text(config)

    # The checkpoint folder gone: before the fix, a silent restart from episode 0.
    (run_dir / "checkpoint").rename(tmp_path / "checkpoint")
    assert_one_line_error(resume(), f"{run_dir / 'checkpoint'} is missing, but the run went on",
                          "from episode 0", "Put the checkpoint folder back")
    (tmp_path / "checkpoint").rename(run_dir / "checkpoint")
    assert {name: (run_dir / name).read_bytes() for name in kept} == kept  # nothing was changed

    # One damaged archived version: before the fix, TypeError on every retry, nothing in the registry log.
    run_id = json.loads(kept["run.json"])["run_id"]
    latest = sorted((run_dir / "registry" / f"{run_id}.student").glob("v*.data"))[-1]
    data = bytearray(latest.read_bytes())
    data[-8:] = bytes(8 - i for i in range(8))  # same size, other bytes: only the hash tells
    latest.write_bytes(bytes(data))
    result = resume()
    assert_one_line_error(result, f"cannot return version {int(latest.stem[1:])} of {run_id}.student",
                          str(latest.with_suffix(".json")), "then resume again")
    assert f"{latest} is damaged" in (run_dir / "logs" / "model_registry.log").read_text()

    # Doing what it says lets the run go on, whole.
    latest.unlink()
    latest.with_suffix(".json").unlink()
    code, stderr = finish(start("--resume", str(run_dir), "--no-progress"), 240)
    assert code == 0, stderr
    assert_whole(run_dir)


# --------------------------------------------------------------------------- 10. registry bounds


@pytest.fixture
def registry_process(tmp_path: Path):
    """A model registry with a 3 MB cache and a retention of the last 2 versions and every 5th."""
    port = free_port()
    archive = tmp_path / "archive"
    argv = [str(VENV_BIN / "mtasp"), "services", "model_registry", "--port", str(port), "--archive_dir",
            str(archive), "--cache_max_bytes", str(3 * 2**20), "--archive_keep_last", "2",
            "--archive_keep_every", "5"]
    process = ServiceProcess("registry", argv, tmp_path)
    try:
        process.wait_ready(lambda: port_open(port))
        yield f"grpc://127.0.0.1:{port}", archive, process
    finally:
        process.stop()


def test_the_registry_cache_is_bounded_by_bytes_and_the_archive_by_its_retention(registry_process):
    import asyncio

    import cogment

    url, archive, process = registry_process
    megabyte = 2**20

    async def exercise() -> tuple[list[bool], list[bool]]:
        from mtasp.spec import cog_settings

        context = cogment.Context(user_id="test", cog_settings=cog_settings)
        registry = await context.get_model_registry_v2(cogment.Endpoint(url))
        for i in range(10):  # published (memory only): 10 MB through a 3 MB cache
            await registry.publish_model("published", bytes([i]) * megabyte, {"i": str(i)})
        for i in range(12):  # stored (archived): 12 versions, of which v5, v10, v11, v12 are kept
            await registry.store_model("stored", bytes([i]) * 1000, {"i": str(i)})
        published = [await registry.retrieve_model("published", v) is not None for v in range(1, 11)]
        stored = [await registry.retrieve_model("stored", v) is not None for v in range(1, 13)]
        return published, stored

    published, stored = asyncio.run(exercise())
    # Before the fix: all 10 published versions stayed (100 items allowed), whatever their size.
    assert published[-1], published
    assert sum(published) <= 3, published
    assert published == [False] * (10 - sum(published)) + [True] * sum(published)
    # Before the fix: all 12 archived versions stayed, for ever.
    assert [v for v, ok in enumerate(stored, start=1) if ok] == [5, 10, 11, 12], stored
    assert sorted(p.name for p in (archive / "stored").glob("v*")) == [
        f"v{n:09d}.{kind}" for n in (5, 10, 11, 12) for kind in ("data", "json")]
    assert process.alive()
