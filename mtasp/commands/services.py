"""``mtasp services NAME``: the embedded Cogment services, with the official flags."""

from __future__ import annotations

import argparse

# service -> module exposing add_arguments(parser) and run(args) -> int
SERVICES: dict[str, tuple[str, str]] = {
    "orchestrator": ("mtasp.embedded.orchestrator.options", "the Cogment orchestrator"),
    "model_registry": ("mtasp.embedded.model_registry.options", "the Cogment model registry (v2 API)"),
    "directory": ("mtasp.embedded.directory.options", "the Cogment directory (service discovery)"),
    "trial_datastore": ("mtasp.embedded.trial_datastore.options",
                        "the Cogment trial datastore (and datalog)"),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from mtasp.cli import add_subcommands

    add_subcommands(parser, SERVICES, dest="service", run_key="_service_run")


def run(args: argparse.Namespace) -> int:
    return args._service_run(args)
