"""Errors that are the user's to fix: the CLI prints them in one line, without a traceback."""

import os


class UserError(Exception):
    """A bad config, a bad endpoint, a missing run folder...: the message says what and where."""


ERROR_FD_VARIABLE = "MTASP_ERROR_FD"


def tell_parent(message: str) -> None:
    """Pass a fatal error's line to the process that started this one, if it gave a pipe for it.

    ``mtasp train`` gives each service it starts the write end of a pipe (its number in
    ``MTASP_ERROR_FD``) and reads it when the service dies: the cause reaches the user even
    when the service's log cannot be written (a full disk) or is interleaved with tracebacks.
    """
    fd = os.environ.get(ERROR_FD_VARIABLE, "")
    if not fd.isdigit():
        return
    try:
        os.set_blocking(int(fd), False)
        line = " ".join(message.split())  # one line, whatever the message held
        os.write(int(fd), (line + "\n").encode(errors="replace")[:4096])
    except OSError:
        pass  # no parent listening any more: the log has it, if it could be written
