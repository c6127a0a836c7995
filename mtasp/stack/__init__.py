"""Process management for ``mtasp train``: start the run's services, watch them, stop them."""
