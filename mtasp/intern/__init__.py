"""Interns: learners that get the teachers' goals but never their demonstrations (the paper's R3).

* :mod:`mtasp.intern.live`: ``mtasp intern --run RUN``, a Cogment client actor that attaches
  to a running training run, plays the intern phase of its trials and learns in its own process;
* :mod:`mtasp.intern.lease`: how the launcher knows a live intern is there;
* :mod:`mtasp.intern.offline`: ``mtasp train --from-goals RUN``, a fresh student trained on a
  finished run's goal dataset (offline trials of its recorded goals, no teachers).

See docs/interns.md.
"""
