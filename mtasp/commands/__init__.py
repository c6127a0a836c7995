"""The ``mtasp`` subcommands that run, evaluate and plot training runs (see ``mtasp.cli``)."""
