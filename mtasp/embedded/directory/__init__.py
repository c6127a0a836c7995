"""The embedded Cogment Directory: service discovery with the official API, flags and rules.

    endpoints.py   ``cogment://discover`` URLs -> what to inquire (shared with the orchestrator)
    database.py    registrations: register, deregister, inquire, persistence file
    health.py      the official health checks (Status on the service's gRPC API, or TCP)
    server.py      the ``cogmentAPI.DirectorySP`` servicer and ``serve``
    options.py     ``mtasp services directory``: the official flags and environment variables
    client.py      a client: register/deregister/inquire/resolve; a service's :class:`Registration`
"""
