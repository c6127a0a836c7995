"""The Directory's registrations: register, deregister and inquire, with the official rules.

The rules are those of the official directory (``directoryServer.go``, ``db.go``):

- a registration gets a random 64-bit id and a 5-character secret; deregistering needs both,
  and the authentication token the registration was made with;
- registering a *permanent* service whose details match a permanent one with the same token
  updates that one (same id and secret) instead of adding a duplicate;
- an inquiry by details matches the type (unless UNKNOWN) and every given property; it sees
  only registrations made with the same token and healthy at their last check, newest first;
- the registrations are saved to the persistence file after each change and reloaded at
  start, marked unhealthy until their first check passes.

The file is JSON (protobuf's JSON mapping for endpoint and details), written atomically.
"""

from __future__ import annotations

import json
import logging
import os
import secrets
import string
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cogment.api import directory_pb2
from google.protobuf import json_format

from mtasp.embedded.directory.endpoints import endpoint_url

log = logging.getLogger("mtasp.directory")

SECRET_LENGTH = 5
_SECRET_ALPHABET = string.ascii_letters + string.digits


class RegistrationError(Exception):
    """A request the Directory refuses; the message is the reply's ``error_msg``."""


@dataclass
class Record:
    service_id: int
    endpoint: directory_pb2.ServiceEndpoint
    details: directory_pb2.ServiceDetails
    permanent: bool
    token: str
    secret: str
    registered_ns: int = field(default_factory=time.time_ns)
    last_check_ns: int = 0
    failed_checks: int = 0
    load: int = 0

    def data(self) -> directory_pb2.FullServiceData:
        return directory_pb2.FullServiceData(endpoint=self.endpoint, service_id=self.service_id,
                                             details=self.details, permanent=self.permanent)

    def matches(self, details: directory_pb2.ServiceDetails) -> bool:
        if details.type != directory_pb2.UNKNOWN_SERVICE and details.type != self.details.type:
            return False
        return all(self.details.properties.get(key) == value for key, value in details.properties.items())


def check_request(request: directory_pb2.RegisterRequest) -> None:
    """The official checks, in order, with their error messages."""
    if not request.endpoint.host:
        raise RegistrationError("Empty host")
    protocol = request.endpoint.protocol
    if not directory_pb2.ServiceEndpoint.GRPC <= protocol <= directory_pb2.ServiceEndpoint.COGMENT:
        raise RegistrationError(f"Invalid protocol [{protocol}]")
    kind = request.details.type
    if not (directory_pb2.TRIAL_LIFE_CYCLE_SERVICE <= kind <= directory_pb2.DIRECTORY_SERVICE
            or kind == directory_pb2.OTHER_SERVICE):
        raise RegistrationError(f"Invalid service type [{kind}]")


class Database:
    """The registrations, kept in memory and saved to ``path`` (none when empty)."""

    def __init__(self, path: str = "", force_permanent: bool = False) -> None:
        self.path = Path(path) if path else None
        self.force_permanent = force_permanent
        self.records: dict[int, Record] = {}
        if self.path is not None:
            self._load()

    def register(self, request: directory_pb2.RegisterRequest, token: str) -> tuple[Record, bool]:
        """The registration and whether it is new (False: a permanent one updated in place)."""
        check_request(request)
        permanent = request.permanent or self.force_permanent
        if request.permanent:
            updated = self._update_permanent(request, token)
            if updated is not None:
                return updated, False
        record = Record(self._new_id(), _copy(request.endpoint), _copy(request.details), permanent, token,
                        "".join(secrets.choice(_SECRET_ALPHABET) for _ in range(SECRET_LENGTH)))
        self.records[record.service_id] = record
        log.info("new registered service %d: %s %s (permanent %s)", record.service_id,
                 directory_pb2.ServiceType.Name(record.details.type), _url(record), permanent)
        self.save()
        return record, True

    def deregister(self, service_id: int, secret: str, token: str) -> None:
        record = self.records.get(service_id)
        if record is None:
            raise RegistrationError(f"Unknown service ID [{service_id}]")
        if record.token != token or record.secret != secret:
            raise RegistrationError("Authentication failure")
        del self.records[service_id]
        log.info("service %d deregistered", service_id)
        self.save()

    def select(self, request: directory_pb2.InquireRequest, token: str) -> list[Record]:
        """Healthy registrations that match and share ``token``, newest first."""
        which = request.WhichOneof("inquiry")
        if which is None:
            raise RegistrationError("Empty request")
        if which == "service_id":
            candidates = [self.records[request.service_id]] if request.service_id in self.records else []
        else:
            candidates = [record for record in self.records.values() if record.matches(request.details)]
        found = [record for record in candidates if record.token == token and record.failed_checks == 0]
        return sorted(found, key=lambda record: record.registered_ns, reverse=True)

    def remove(self, service_id: int) -> None:
        if self.records.pop(service_id, None) is not None:
            self.save()

    def _update_permanent(self, request: directory_pb2.RegisterRequest, token: str) -> Record | None:
        updated = None
        for record in [r for r in self.records.values() if r.matches(request.details) and r.token == token]:
            if updated is not None:  # a partial match to several: keep one
                del self.records[record.service_id]
                continue
            record.endpoint, record.details = _copy(request.endpoint), _copy(request.details)
            record.last_check_ns, record.failed_checks = time.time_ns(), 0
            log.info("permanent service %d updated", record.service_id)
            updated = record
        if updated is not None:
            self.save()
        return updated

    def _new_id(self) -> int:
        while True:
            service_id = secrets.randbits(64)
            if service_id and service_id not in self.records:
                return service_id

    def save(self) -> None:
        if self.path is None:
            return
        document = {str(sid): _record_to_json(record) for sid, record in self.records.items()}
        partial = self.path.with_name(self.path.name + ".partial")
        try:
            partial.write_text(json.dumps(document, indent=1))
            os.replace(partial, self.path)
        except OSError as error:
            log.warning("could not save the registrations to %s: %s", self.path, error)

    def _load(self) -> None:
        if self.path is None:
            return
        try:
            text = self.path.read_text() if self.path.exists() else ""
            document = json.loads(text) if text.strip() else {}
            for sid, item in document.items():
                record = _record_from_json(int(sid), item)
                record.failed_checks = 1  # unhealthy until the first check passes
                self.records[record.service_id] = record
        except (OSError, ValueError, KeyError, TypeError, json_format.ParseError) as error:
            self.records.clear()
            log.warning("could not load the persistence file %s, starting empty: %s", self.path, error)
            return
        log.info("loaded %d entries from persistence file %s", len(self.records), self.path)
        if not self.path.exists():
            self.save()  # created at start, as the official one does


def _copy(message: Any) -> Any:
    duplicate = type(message)()
    duplicate.CopyFrom(message)
    return duplicate


def _url(record: Record) -> str:
    return endpoint_url(record.endpoint)


def _record_to_json(record: Record) -> dict:
    return {"endpoint": json_format.MessageToDict(record.endpoint),
            "details": json_format.MessageToDict(record.details),
            "permanent": record.permanent, "token": record.token, "secret": record.secret,
            "registered_ns": record.registered_ns}


def _record_from_json(service_id: int, item: dict) -> Record:
    return Record(service_id, json_format.ParseDict(item["endpoint"], directory_pb2.ServiceEndpoint()),
                  json_format.ParseDict(item["details"], directory_pb2.ServiceDetails()),
                  bool(item["permanent"]), str(item["token"]), str(item["secret"]),
                  int(item["registered_ns"]))
