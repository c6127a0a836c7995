"""Reading what a tracker stored, from its own store: W&B's offline run file, MLflow's local store.

W&B (0.31) ships no reader for its offline ``run-ID.wandb`` files; the format is LevelDB's log
format (32 KiB blocks of records, each a 7-byte header: CRC-32C, little-endian length, type)
after a 7-byte ``:W&B`` header, and each record is a ``wandb.proto.wandb_internal_pb2.Record``.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path
from typing import Any

BLOCK = 32 * 1024
HEADER = 7
FULL, FIRST, MIDDLE, LAST = 1, 2, 3, 4


def wandb_records(path: Path) -> list[Any]:
    """Every record of a W&B run file, in order."""
    from wandb.proto import wandb_internal_pb2

    data = path.read_bytes()
    assert data[:4] == b":W&B", f"{path} is not a W&B run file"
    records, position, pending = [], HEADER, b""
    while position + HEADER <= len(data):
        left_in_block = BLOCK - position % BLOCK
        if left_in_block < HEADER:  # the block's tail is padding
            position += left_in_block
            continue
        _checksum, length, kind = struct.unpack("<IHB", data[position:position + HEADER])
        chunk = data[position + HEADER:position + HEADER + length]
        position += HEADER + length
        if kind == 0 and length == 0:
            continue
        pending = chunk if kind in (FULL, FIRST) else pending + chunk
        if kind in (FULL, LAST):
            record = wandb_internal_pb2.Record()
            record.ParseFromString(pending)
            records.append(record)
    assert records, f"{path}: no records"
    assert records[-1].WhichOneof("record_type") == "exit", f"{path}: incomplete (no exit record)"
    return records


def wandb_history(path: Path) -> list[dict[str, Any]]:
    """The rows ``run.log`` wrote, as {key: value}."""
    rows = []
    for record in wandb_records(path):
        if record.WhichOneof("record_type") == "history":
            rows.append({item.key or "/".join(item.nested_key): json.loads(item.value_json)
                         for item in record.history.item})
    return rows


def wandb_config(path: Path) -> dict[str, Any]:
    """The run's config, as W&B recorded it (``{key: value}``)."""
    config: dict[str, Any] = {}
    for record in wandb_records(path):
        if record.WhichOneof("record_type") == "config":
            for item in record.config.update:
                value = json.loads(item.value_json)
                config[item.key] = value.get("value", value) if isinstance(value, dict) else value
        elif record.WhichOneof("record_type") == "run" and record.run.config.update:
            for item in record.run.config.update:
                value = json.loads(item.value_json)
                config[item.key] = value.get("value", value) if isinstance(value, dict) else value
    return config


def the_wandb_run_file(run_dir: Path) -> Path:
    files = sorted((run_dir / "wandb").glob("offline-run-*/run-*.wandb"))
    assert len(files) == 1, f"expected one offline W&B run under {run_dir / 'wandb'}, found {files}"
    return files[0]


def mlflow_metric(uri: str, experiment: str, key: str) -> tuple[Any, list[tuple[int, float]]]:
    """The one run of ``experiment`` in the store at ``uri`` and its history of ``key`` (step, value)."""
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=uri)
    found = client.get_experiment_by_name(experiment)
    assert found is not None, f"no experiment {experiment!r} in {uri}"
    runs = client.search_runs([found.experiment_id])
    assert len(runs) == 1, f"expected one run in {experiment!r}, found {len(runs)}"
    history = client.get_metric_history(runs[0].info.run_id, key)
    return runs[0], sorted((m.step, m.value) for m in history)
