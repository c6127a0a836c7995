"""Errors that are the user's to fix: the CLI prints them in one line, without a traceback."""


class UserError(Exception):
    """A bad config, a bad endpoint, a missing run folder...: the message says what and where."""
