"""The ``mtasp`` command line: subcommands load only what they need."""

import subprocess
import sys

import pytest

from mtasp.cli import build_parser


def imports_of(argv: list[str]) -> set[str]:
    """The heavy modules that building the parser for ``argv`` imports, in a fresh interpreter."""
    code = (
        f"import sys; from mtasp.cli import build_parser; build_parser({argv!r}); "
        "print(' '.join(m for m in ('torch', 'pybullet', 'mujoco') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return set(out.stdout.split())


def test_service_commands_do_not_import_the_learning_stack():
    assert imports_of(["services", "orchestrator", "--lifecycle_port", "9000"]) == set()
    assert imports_of(["services", "model_registry"]) == set()


def modules_loaded_by(module: str) -> set[str]:
    """The heavy modules that importing ``module`` loads, in a fresh interpreter."""
    code = (f"import sys, {module}; "
            "print(' '.join(m for m in ('torch', 'pybullet', 'mujoco') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-P", "-c", code], capture_output=True, text=True, check=True)
    return set(out.stdout.split())


@pytest.mark.parametrize("module", ["mtasp.commands.train", "mtasp.app.orchestrator.launcher"])
def test_what_runs_before_and_beside_the_services_starts_no_torch(module: str) -> None:
    # mtasp train spawns the services only once its own imports are done, and the launcher
    # starts once they are up: torch's second of imports on either is the stack's start-up.
    assert modules_loaded_by(module) == set()


def test_the_chosen_subcommand_is_fully_built():
    args = build_parser(["plot", "runs/x"]).parse_args(["plot", "runs/x"])
    assert callable(args._run)


def test_an_unknown_subcommand_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exit_info:
        build_parser(["frobnicate"]).parse_args(["frobnicate"])
    assert exit_info.value.code == 2
    assert "invalid choice: 'frobnicate'" in capsys.readouterr().err
