"""Trials in and out of a datastore: the file format and the operations of ``cogment client trial_datastore``.

The file is the official one (``clients/datastore/trialSamplesFile.go``): the 16 bytes
``COGMENTTRIALS001``, then length-prefixed (uint32 little-endian) protobuf messages: one
``TrialSamplesFileHeader`` (the trials' params by id), then ``StoredTrialSample``s. So files
exported by either tool import into either datastore.
"""

from __future__ import annotations

import struct
import time
from collections.abc import Iterator
from typing import Any, BinaryIO

import grpc
from cogment.api import common_pb2, trial_datastore_pb2, trial_datastore_pb2_grpc

MAGIC = b"COGMENTTRIALS001"
_SIZE = struct.Struct("<I")
TRIALS_PER_REQUEST = 10
COGMENT_VERSION = "2.22.0"


class TransferError(Exception):
    """A bad file, or trials that cannot be exported or imported; the message says which."""


def write_message(stream: BinaryIO, message: Any) -> int:
    data = message.SerializeToString()
    stream.write(_SIZE.pack(len(data)) + data)
    return _SIZE.size + len(data)


def read_messages(stream: BinaryIO) -> Iterator[bytes]:
    while size := stream.read(_SIZE.size):
        if len(size) != _SIZE.size:
            raise TransferError("the file ends in the middle of a message size")
        (length,) = _SIZE.unpack(size)
        data = stream.read(length)
        if len(data) != length:
            raise TransferError(f"the file ends in the middle of a message ({len(data)} of {length} bytes)")
        yield data


async def export_trials(
    stub: trial_datastore_pb2_grpc.TrialDatastoreSPStub,
    trial_ids: list[str],
    stream: BinaryIO,
    timeout: float,
) -> int:
    """Write every sample the trials have now; the bytes written."""
    params: dict[str, common_pb2.TrialParams] = {}
    counts: dict[str, int] = {}
    for start in range(0, len(trial_ids), TRIALS_PER_REQUEST):
        request = trial_datastore_pb2.RetrieveTrialsRequest(
            trial_ids=trial_ids[start : start + TRIALS_PER_REQUEST]
        )
        for info in (await stub.RetrieveTrials(request, timeout=timeout, wait_for_ready=True)).trial_infos:
            if info.samples_count > 0:
                params[info.trial_id], counts[info.trial_id] = info.params, info.samples_count
    if not counts:
        raise TransferError("no samples to export for selected trials")
    header = trial_datastore_pb2.TrialSamplesFileHeader(export_timestamp=time.time_ns(), trial_params=params)
    header.version_info.versions.add(name="cogment", version=COGMENT_VERSION)
    stream.write(MAGIC)
    written = len(MAGIC) + write_message(stream, header)
    replies = stub.RetrieveSamples(
        trial_datastore_pb2.RetrieveSamplesRequest(trial_ids=list(counts)),
        timeout=timeout,
        wait_for_ready=True,
    )
    async for reply in replies:
        sample = reply.trial_sample
        if counts.get(sample.trial_id, 0) > 0:  # a live trial: only the samples it had when asked
            written += write_message(stream, sample)
            counts[sample.trial_id] -= 1
        if not any(counts.values()):
            replies.cancel()
            break
    return written


async def import_trials(
    stub: trial_datastore_pb2_grpc.TrialDatastoreSPStub,
    stream: BinaryIO,
    user_id: str,
    prefix: str,
    timeout: float,
) -> dict[str, int]:
    """Add the file's trials (ids prefixed) and samples; refuses trials that exist already."""
    if stream.read(len(MAGIC)) != MAGIC:
        raise TransferError(f"not a trial samples file (it does not start with {MAGIC.decode()})")
    messages = read_messages(stream)
    header = trial_datastore_pb2.TrialSamplesFileHeader.FromString(next(messages, b""))
    wanted = [prefix + trial_id for trial_id in header.trial_params]
    existing = await stub.RetrieveTrials(
        trial_datastore_pb2.RetrieveTrialsRequest(trial_ids=wanted), timeout=timeout, wait_for_ready=True
    )
    if existing.trial_infos:
        names = sorted(info.trial_id for info in existing.trial_infos)
        raise TransferError(f"trials {names} already exist in target datastore, import aborted")
    counts: dict[str, int] = {}
    for data in messages:
        sample = trial_datastore_pb2.StoredTrialSample.FromString(data)
        trial_id = prefix + sample.trial_id
        metadata = (("trial-id", trial_id),)
        if trial_id not in counts:
            if sample.trial_id not in header.trial_params:
                raise TransferError(
                    f"read sample from trial [{sample.trial_id}], this trial parameters are"
                    " missing from the file"
                )
            await stub.AddTrial(
                trial_datastore_pb2.AddTrialRequest(
                    user_id=user_id, trial_params=header.trial_params[sample.trial_id]
                ),
                metadata=metadata,
                timeout=timeout,
            )
            counts[trial_id] = 0
        sample.trial_id = ""
        await stub.AddSample(
            iter([trial_datastore_pb2.AddSampleRequest(trial_sample=sample)]),
            metadata=metadata,
            timeout=timeout,
        )
        counts[trial_id] += 1
    return counts


def rpc_details(error: grpc.aio.AioRpcError) -> str:
    return error.details() or error.code().name
