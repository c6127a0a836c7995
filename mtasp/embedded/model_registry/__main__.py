"""``python -m mtasp.embedded.model_registry``: the same as ``mtasp services model_registry``."""

from __future__ import annotations

import argparse
import sys

from mtasp.embedded.model_registry import options as cli
from mtasp.errors import UserError


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m mtasp.embedded.model_registry",
                                     description="the Cogment model registry (v2 API)")
    cli.add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return cli.run(args)
    except UserError as error:
        print(f"model_registry: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
