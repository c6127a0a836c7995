"""``mtasp services NAME``: the embedded Cogment services, with the official flags."""

from __future__ import annotations

import argparse
import importlib

# service -> module exposing add_arguments(parser) and run(args) -> int
SERVICES: dict[str, tuple[str, str]] = {
    "orchestrator": ("mtasp.services.orchestrator.cli", "the Cogment orchestrator"),
    "model_registry": ("mtasp.services.model_registry.cli", "the Cogment model registry (v2 API)"),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    subparsers = parser.add_subparsers(dest="service", required=True, metavar="SERVICE")
    for name, (module_name, help_text) in SERVICES.items():
        module = importlib.import_module(module_name)
        subparser = subparsers.add_parser(name, help=help_text, description=help_text)
        module.add_arguments(subparser)
        subparser.set_defaults(_service_run=module.run)


def run(args: argparse.Namespace) -> int:
    return args._service_run(args)
