"""Regenerate ``pypi_taken_names.txt``: names this repository could install at the top level that PyPI has.

The candidates are every top-level folder and module of the checkout (what a naive
``packages=find_packages()`` would install: ``trainer``, ``environment``, ...) plus the
distribution's own name. A name is taken when a PyPI project of that (normalised) name
exists in a listing of PyPI's projects: a tab-separated file whose first column is the
project name, such as the one this workplace keeps (``pypi.tsv``, made on one day, so
re-run it against a newer listing now and then). Nothing is downloaded here.

Usage: ``python tests/packaging/taken_names.py PYPI_LISTING.tsv > tests/packaging/pypi_taken_names.txt``
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
SKIP = {"docs"}  # folders that hold no Python


def normalise(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def candidates() -> list[str]:
    names = {path.stem if path.suffix == ".py" else path.name for path in REPO.iterdir()
             if not path.name.startswith(".") and path.name not in SKIP
             and (path.is_dir() or path.suffix == ".py")}
    return sorted(names | {"mtasp"})


def taken(listing: Path, names: list[str]) -> list[str]:
    wanted = {normalise(name): name for name in names}
    found = set()
    with listing.open(encoding="utf-8", errors="replace") as handle:
        next(handle)  # the header
        for line in handle:
            key = normalise(line.split("\t", 1)[0])
            if key in wanted:
                found.add(wanted[key])
    return sorted(found)


def main(argv: list[str]) -> int:
    listing = Path(argv[1])
    names = candidates()
    print("# Names this repository could install at the top level that PyPI projects already use.")
    print(f"# Made by tests/packaging/taken_names.py from a PyPI listing ({listing.name}); candidates:")
    print(f"# {', '.join(names)}")
    for name in taken(listing, names):
        print(name)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
