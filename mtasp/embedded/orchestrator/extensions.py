"""Where the embedded orchestrator may differ from the official one: named, off by default.

``mtasp services orchestrator`` behaves as the official orchestrator (cogment v2.22.0) unless
told otherwise with ``--mtasp_extensions NAME[,NAME...]`` (or ``all``; environment variable
``MTASP_ORCHESTRATOR_EXTENSIONS``). The embedded stack (``mtasp train``) turns them all on,
unless the run's ``services.semantics`` is ``official``. docs/cogment-protocol-notes.md lists
each one and the tests that cover both sides.
"""

from __future__ import annotations

from mtasp.embedded.serving import parse_extensions as parse_named_extensions

EXTENSIONS: dict[str, str] = {
    "stale_sweep": "look for stale trials (max_inactivity) every second; official: only when trials start"
                   " (at each garbage collection)",
    "clean_refusal": "a refused StartTrial leaves no trial behind (watchers see it ENDED);"
                     " official: it stays INITIALIZING forever and holds its id",
    "environment_disconnect": "an environment whose stream fails hard-ends its trial; official: logged,"
                              " the trial is left to max_inactivity",
    "bad_tick": "observations for a wrong tick hard-end the trial; official: logged and ignored",
    "hook_deadline": "pre-trial hooks get a 30 s deadline; official: none",
}


def parse_extensions(text: str) -> frozenset[str]:
    """``a,b`` or ``all`` -> the set of names; an unknown name is a :class:`UserError`."""
    return parse_named_extensions(text, EXTENSIONS)
