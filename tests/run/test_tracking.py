"""Experiment trackers against their real local stores, and the errors that name the fix."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from mtasp.config.run import TrackingConfig
from mtasp.errors import UserError
from mtasp.run import tracking
from mtasp.run.tracking import check_tracker, flatten, open_tracker, wandb_mode
from tests.helpers.trackers import mlflow_metric, the_wandb_run_file, wandb_config, wandb_history

CONFIG = {"task": "fetch-reach", "seed": 3, "td3": {"batch_size": 16}, "network": {"hidden_sizes": [8, 8]}}
ROWS = [("metrics", {"episode": 1, "coverage": 0.25, "loss/student/q": -0.5, "note": "text"}),
        ("eval", {"episode": 0, "success_rate": 0.0}),
        ("metrics", {"episode": 2, "coverage": 0.5, "loss/student/q": float("nan")}),
        ("eval", {"episode": 2, "success_rate": 0.75})]


def send_a_run(settings: TrackingConfig, run_dir: Path, picture: Path) -> None:
    tracker = open_tracker(settings, run_dir, "r-test-1", CONFIG)
    assert tracker is not None
    assert tracker.tracker is not None
    for table, row in ROWS:
        tracker.log_metrics(table, row)
    tracker.log_files([picture])
    assert tracker.tracker is not None, "the tracker failed and was dropped (see the log)"
    tracker.close()


@pytest.fixture
def picture(tmp_path: Path) -> Path:
    from matplotlib.figure import Figure

    from mtasp.run.figures import png_bytes

    figure = Figure(figsize=(2, 2))
    figure.add_subplot().plot([0, 1], [1, 0])
    path = tmp_path / "plot.png"
    path.write_bytes(png_bytes(figure))
    return path


def test_unknown_tracker_names_the_closest_one():
    with pytest.raises(UserError, match=r"unknown tracker 'mlfow'; did you mean 'mlflow'\? "
                                        r"trackers: wandb, mlflow"):
        check_tracker("mlfow")
    with pytest.raises(UserError, match=r"unknown tracker 'tensorboard'; trackers: wandb, mlflow$"):
        check_tracker("tensorboard")


@pytest.mark.parametrize("name", ["wandb", "mlflow"])
def test_a_tracker_whose_extra_is_missing_names_the_extra(name, monkeypatch):
    real_find_spec = importlib.util.find_spec
    monkeypatch.setattr(tracking.importlib.util, "find_spec",
                        lambda module, *a: None if module == name else real_find_spec(module, *a))
    with pytest.raises(UserError, match=rf"--track {name} needs the {name} package, which is not installed: "
                                        rf"pip install 'mtasp\[{name}\]'"):
        check_tracker(name)


def test_no_tracker_by_default(tmp_path):
    assert open_tracker(TrackingConfig(), tmp_path, "r1", CONFIG) is None


def test_flatten_gives_dotted_params():
    assert flatten(CONFIG) == {"task": "fetch-reach", "seed": "3", "td3.batch_size": "16",
                               "network.hidden_sizes": "[8, 8]"}


def test_wandb_is_offline_unless_logged_in(monkeypatch, tmp_path):
    monkeypatch.delenv("WANDB_API_KEY", raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))  # no ~/.netrc
    monkeypatch.delenv("NETRC", raising=False)
    assert wandb_mode("auto") == "offline"
    (tmp_path / ".netrc").write_text("machine api.wandb.ai\n  login user\n  password k\n")
    (tmp_path / ".netrc").chmod(0o600)
    assert wandb_mode("auto") == "online"
    assert wandb_mode("offline") == "offline"
    monkeypatch.setenv("WANDB_API_KEY", "k")
    (tmp_path / ".netrc").unlink()
    assert wandb_mode("auto") == "online"


def test_mlflow_run_is_read_back_from_the_local_store(tmp_path, picture):
    pytest.importorskip("mlflow")
    run_dir = tmp_path / "runs" / "one"
    run_dir.mkdir(parents=True)
    send_a_run(TrackingConfig(backend="mlflow", project="unit"), run_dir, picture)
    uri = f"sqlite:///{tmp_path / 'runs' / 'mlflow.db'}"
    run, coverage = mlflow_metric(uri, "unit", "metrics/coverage")
    assert coverage == [(1, 0.25), (2, 0.5)]
    assert mlflow_metric(uri, "unit", "eval/success_rate")[1] == [(0, 0.0), (2, 0.75)]
    assert mlflow_metric(uri, "unit", "metrics/loss/student/q")[1] == [(1, -0.5)]  # NaN left out
    assert run.data.params["td3.batch_size"] == "16"
    assert run.data.params["network.hidden_sizes"] == "[8, 8]"
    assert run.info.status == "FINISHED"
    assert run.info.run_name == "one"
    assert (tmp_path / "runs" / "mlartifacts").is_dir()
    from mlflow.tracking import MlflowClient

    artifacts = MlflowClient(tracking_uri=uri).list_artifacts(run.info.run_id, "figures")
    assert [a.path for a in artifacts] == ["figures/plot.png"]


def test_wandb_offline_run_is_read_back_from_its_run_file(tmp_path, picture, monkeypatch):
    pytest.importorskip("wandb")
    monkeypatch.delenv("WANDB_API_KEY", raising=False)
    monkeypatch.delenv("WANDB_MODE", raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))  # not logged in: offline
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    send_a_run(TrackingConfig(backend="wandb", project="unit"), run_dir, picture)
    path = the_wandb_run_file(run_dir)
    rows = wandb_history(path)
    coverage = [(row["episode"], row["metrics/coverage"]) for row in rows if "metrics/coverage" in row]
    success = [(row["episode"], row["eval/success_rate"]) for row in rows if "eval/success_rate" in row]
    assert coverage == [(1, 0.25), (2, 0.5)]
    assert success == [(0, 0.0), (2, 0.75)]
    assert not any("metrics/note" in row for row in rows)
    images = [row for row in rows if row.get("figures/plot/_type") == "image-file"]
    assert len(images) == 1
    assert (path.parent / "files" / images[0]["figures/plot/path"]).read_bytes()[:4] == b"\x89PNG"
    assert wandb_config(path)["td3"] == {"batch_size": 16}


def test_a_failing_tracker_is_dropped_and_the_run_goes_on(caplog):
    class Broken:
        def log_metrics(self, table, row):
            raise ConnectionError("the server went away")

    guarded = tracking.GuardedTracker("mlflow", Broken())  # type: ignore[arg-type]
    guarded.log_metrics("metrics", {"episode": 1, "coverage": 0.1})
    guarded.log_metrics("metrics", {"episode": 2, "coverage": 0.2})  # no second error
    guarded.close()
    errors = [r for r in caplog.records if r.levelname == "ERROR"]
    assert len(errors) == 1
    assert "the server went away" in errors[0].getMessage()
