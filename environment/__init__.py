"""The MT-ASP Cogment environment service: one trial is one teacher-student turn.

Run it with ``python -m mtasp.app.environment --port 9001``. The phase logic is
:class:`mtasp.trial.turn.TurnMachine`; this package only wires it to Cogment sessions.
"""
