"""Resolving a trial's ``cogment://discover`` endpoints through the Directory, at StartTrial.

Like the official orchestrator, each discovery endpoint is inquired when the trial starts and
the newest healthy match is used; the trial is refused, with the component and the query in
the message, when there is no directory, no match, or the directory cannot be reached. A
running trial never asks the directory again, so losing it leaves running trials alone.
"""

from __future__ import annotations

from mtasp.embedded.directory.client import DirectoryClient, DirectoryError
from mtasp.embedded.orchestrator.params import CheckedParams, Endpoint, ParamsError, PlannedParams


async def resolve(endpoint: Endpoint, directory: DirectoryClient | None, component: str) -> Endpoint:
    """``endpoint`` with its query answered; ``component`` prefixes errors (``Actor [a]``)."""
    if endpoint.query is None:
        return endpoint
    if directory is None:
        raise ParamsError(f"{component} endpoint error: [No directory service defined to inquire discovery"
                          f" endpoint: [{endpoint.query.url}]]")
    try:
        address = await directory.resolve(endpoint.query)
    except DirectoryError as error:
        raise ParamsError(f"{component} endpoint error: [{error}]") from None
    return Endpoint(address)


async def resolve_trial(planned: PlannedParams, directory: DirectoryClient | None) -> CheckedParams:
    """``planned`` with every discovery endpoint replaced by the address the directory gives."""
    params = planned.params
    env_name = params.environment.name
    environment = await resolve(planned.environment, directory, f"Environment [{env_name}]")
    if environment.address is None:
        raise ParamsError(f"Environment [{env_name}] endpoint resolved to 'client'")
    actors = tuple([await resolve(endpoint, directory, f"Actor [{actor.name}]")
                    for actor, endpoint in zip(params.actors, planned.actors, strict=True)])
    datalog = None
    if planned.datalog is not None:
        datalog = (await resolve(planned.datalog, directory, "Datalog")).address
        if datalog is None:
            raise ParamsError("Datalog endpoint resolved to 'client'")
    return CheckedParams(params, environment.address, actors, datalog)
