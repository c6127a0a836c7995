"""Every embedded service takes over SIGTERM before it adds its first port.

gRPC listens from ``add_port`` on, so a launcher that sees the port open may send SIGTERM
at once (``tests/embedded/orchestrator/test_status_file.py`` does). A service whose
handlers came after its ports died of that signal (exit -15) on a loaded machine instead of
stopping cleanly. Here each service's ``run`` meets an ``add_port`` that records which
SIGTERM handler is in place and then fails, as a taken port would.
"""

from __future__ import annotations

import argparse
import importlib
import signal

import pytest

from mtasp.commands.services import SERVICES
from mtasp.errors import UserError

# service -> its flags for a run in tmp_path (what each needs beyond its defaults)
ARGV = {
    "orchestrator": ["--lifecycle_port", "9000", "--actor_port", "9001"],
    "model_registry": ["--archive_dir", "{tmp}/archive"],
    "directory": ["--persistence_file", "{tmp}/directory-data"],
    "trial_datastore": [],
}

# where each service's server module imports add_port into
SERVER_MODULES = {
    "orchestrator": "mtasp.embedded.orchestrator.options",
    "model_registry": "mtasp.embedded.model_registry.server",
    "directory": "mtasp.embedded.directory.server",
    "trial_datastore": "mtasp.embedded.trial_datastore.server",
}


class PortTakenError(OSError):
    pass


@pytest.mark.parametrize("service", sorted(SERVICES))
def test_sigterm_is_handled_before_the_first_port_is_added(service, tmp_path, monkeypatch):
    options = importlib.import_module(SERVICES[service][0])
    parser = argparse.ArgumentParser()
    options.add_arguments(parser)
    args = parser.parse_args([flag.format(tmp=tmp_path) for flag in ARGV[service]])
    handlers = []

    def add_port(*_args, **_kwargs):
        handlers.append(signal.getsignal(signal.SIGTERM))
        raise PortTakenError("port taken")

    monkeypatch.setattr(importlib.import_module(SERVER_MODULES[service]), "add_port", add_port)
    with pytest.raises(UserError, match="port taken"):
        options.run(args)
    assert handlers, f"{service} never added a port"
    assert handlers[0] is not signal.SIG_DFL, f"{service} added a port before taking SIGTERM"
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # given back once the service ended
