"""Python implementations of the Cogment services this project needs on one machine.

``orchestrator`` and ``model_registry`` speak the Cogment v2 protocol, so code written
against the ``cogment`` SDK cannot tell them from the official ones
(see ``docs/cogment-protocol-notes.md``).
"""

from mtasp.sdk.requirement import require_cogment

require_cogment()  # every module below imports cogment: one clear line if it is missing
