"""``mtasp client trial_datastore|datastore list_trials|export|import|delete_trials``.

The official ``cogment client trial_datastore`` command line (``packages/cli/cmd/client/datastore*.go``):
``--endpoint`` (``COGMENT_TRIAL_DATASTORE_ENDPOINT``, default ``grpc://localhost:9003``), the same
arguments and the same printed lines.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import sys
from collections.abc import Mapping
from pathlib import Path

import grpc
from cogment.api import common_pb2, trial_datastore_pb2, trial_datastore_pb2_grpc
from google.protobuf import json_format

from mtasp.embedded.directory.client import grpc_address
from mtasp.embedded.directory.endpoints import EndpointError, parse_properties
from mtasp.embedded.trial_datastore.transfer import TransferError, export_trials, import_trials, rpc_details
from mtasp.errors import UserError

DEFAULT_ENDPOINT = "grpc://localhost:9003"


def add_datastore_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--endpoint",
        default=os.environ.get("COGMENT_TRIAL_DATASTORE_ENDPOINT") or DEFAULT_ENDPOINT,
        help=f"the datastore endpoint URL (env COGMENT_TRIAL_DATASTORE_ENDPOINT, default {DEFAULT_ENDPOINT})",
    )
    commands = parser.add_subparsers(dest="datastore_command", required=True, metavar="COMMAND")
    listing = commands.add_parser("list_trials", aliases=["list"], help="list the stored trials")
    listing.add_argument("--count", type=int, default=10, help="maximum number of trials to retrieve")
    listing.add_argument(
        "--properties", default="", help="desired trial properties ('name=value,name=value')"
    )
    listing.add_argument(
        "--from",
        dest="from_handle",
        default="",
        help="handle of the first trial to retrieve (a previous call's next trial handle)",
    )
    export = commands.add_parser("export", help="export all the samples of the desired trials")
    export.add_argument("--file", default="", help="output file (default: stdout)")
    export.add_argument("trial_ids", nargs="+", metavar="TRIAL_ID")
    importing = commands.add_parser("import", help="import trials and their samples")
    importing.add_argument("--file", default="", help="input file (default: stdin)")
    importing.add_argument("--prefix", default="", help="prefix added to the imported trial ids")
    importing.add_argument("--user_id", default="cogment CLI", help="user id of the imported trials")
    delete = commands.add_parser("delete_trials", aliases=["delete"], help="delete stored trials")
    delete.add_argument("trial_ids", nargs="+", metavar="TRIAL_ID")


def _table(rows: list[list[str]]) -> str:
    widths = [max(len(row[column]) for row in rows) for column in range(len(rows[0]))]
    return "\n".join(
        "  ".join(cell.ljust(width) for cell, width in zip(row, widths, strict=True)).rstrip() for row in rows
    )


def _format_properties(properties: Mapping[str, str]) -> str:
    return ",".join(f"{key}={value}" if value else key for key, value in properties.items())


async def _list(stub: trial_datastore_pb2_grpc.TrialDatastoreSPStub, args: argparse.Namespace,
                timeout: float) -> None:
    if args.count <= 0:
        raise UserError('invalid argument "--count" specified, expected a strictly positive number')
    try:
        properties = parse_properties(args.properties)
    except ValueError as error:
        raise UserError(f'invalid argument "--properties" specified, {error}') from None
    reply = await stub.RetrieveTrials(
        trial_datastore_pb2.RetrieveTrialsRequest(
            trials_count=args.count, trial_handle=args.from_handle, properties=properties
        ),
        timeout=timeout,
        wait_for_ready=True,
    )
    if args.console_output == "json":
        print(json_format.MessageToJson(reply))
        return
    rows = [["TRIAL ID", "USER ID", "STATE", "SAMPLES", "ACTORS", "PROPERTIES"]]
    rows += [
        [
            info.trial_id,
            info.user_id,
            common_pb2.TrialState.Name(info.last_state),
            str(info.samples_count),
            str(len(info.params.actors)),
            _format_properties(info.params.properties),
        ]
        for info in reply.trial_infos
    ]
    source = f" from <{args.from_handle}>" if args.from_handle else ""
    print(_table(rows))
    print(
        f"{len(reply.trial_infos)} trials retrieved{source}, next trial handle is <{reply.next_trial_handle}>"
    )


def _say(args: argparse.Namespace, message: str, **fields: object) -> None:
    print(json.dumps({"message": message, **fields}) if args.console_output == "json" else message)


async def _export(stub: trial_datastore_pb2_grpc.TrialDatastoreSPStub, args: argparse.Namespace,
                  timeout: float) -> None:
    if not args.file:
        await export_trials(stub, args.trial_ids, sys.stdout.buffer, timeout)
        return
    path = await asyncio.to_thread(Path(args.file).resolve)
    stream = await asyncio.to_thread(path.open, "wb")
    with stream:
        written = await export_trials(stub, args.trial_ids, stream, timeout)
    _say(
        args,
        f"{len(args.trial_ids)} trials exported to {str(path)!r} ({written} B written)",
        bytes=written,
        trial_ids=args.trial_ids,
        filepath=str(path),
    )


async def _import(stub: trial_datastore_pb2_grpc.TrialDatastoreSPStub, args: argparse.Namespace,
                  timeout: float) -> None:
    path = str(await asyncio.to_thread(Path(args.file).resolve)) if args.file else "stdin"
    source = await asyncio.to_thread(Path(args.file).open, "rb") if args.file else None
    with source if source is not None else contextlib.nullcontext(sys.stdin.buffer) as stream:
        counts = await import_trials(stub, stream, args.user_id, args.prefix, timeout)
    samples = sum(counts.values())
    _say(
        args,
        f"{len(counts)} trials imported ({samples} samples) from {path!r}",
        samples_count=samples,
        trials=[{"trial_id": trial_id, "samples_count": count} for trial_id, count in counts.items()],
        filepath=path,
    )


async def _delete(stub: trial_datastore_pb2_grpc.TrialDatastoreSPStub, args: argparse.Namespace,
                  timeout: float) -> None:
    await stub.DeleteTrials(
        trial_datastore_pb2.DeleteTrialsRequest(trial_ids=args.trial_ids),
        timeout=timeout,
        wait_for_ready=True,
    )
    _say(args, f"{len(args.trial_ids)} trials no longer stored", trial_ids=args.trial_ids)


COMMANDS = {
    "list_trials": _list,
    "list": _list,
    "export": _export,
    "import": _import,
    "delete_trials": _delete,
    "delete": _delete,
}


async def _run(args: argparse.Namespace, timeout: float) -> None:
    async with grpc.aio.insecure_channel(grpc_address(args.endpoint)) as channel:
        stub = trial_datastore_pb2_grpc.TrialDatastoreSPStub(channel)
        await COMMANDS[args.datastore_command](stub, args, timeout)


def run_datastore(args: argparse.Namespace, timeout: float) -> int:
    try:
        asyncio.run(_run(args, timeout))
    except EndpointError as error:
        raise UserError(f"--endpoint: {error}") from None
    except grpc.aio.AioRpcError as error:
        raise UserError(f"trial datastore {args.endpoint}: {rpc_details(error)}") from None
    except (TransferError, OSError) as error:
        raise UserError(str(error)) from None
    return 0
