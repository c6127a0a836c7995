"""The MT-ASP Cogment environment service: one trial is one teacher-student turn.

Run it with ``python -m environment --port 9001``. The phase logic is
:class:`mtasp.turn.TurnMachine`; this package only wires it to Cogment sessions.
"""
