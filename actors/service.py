"""The actor implementations: act with the latest published weights, report their version.

Per trial, an actor reads its :class:`~mtasp.spec.pb.ActorConfig` (model, role, noise,
seed, the minimum policy version), pins the latest policy of at least that version, and
answers every observation: with the policy's action when the observation announces its
own phase, with an empty action otherwise. The actions of all the trials in flight that
use one policy are computed together, one forward pass on a worker thread
(:class:`~actors.inference.InferenceBatcher`). Training trials add Gaussian exploration
noise; evaluation trials (``deterministic``) do not.
"""

from __future__ import annotations

import json
import logging
from typing import Any

import cogment
import numpy as np
from cogment.actor import ActorSession

from mtasp.config.algorithm import NetworkConfig
from mtasp.config.base import from_dict
from mtasp.roles import ROLES
from mtasp.sdk.context import Offload
from mtasp.sdk.model_sync import PolicyStore
from mtasp.spec import pb
from mtasp.tasks.catalog import task_spec
from mtasp.trial import codec

from .inference import InferenceBatcher

log = logging.getLogger("mtasp.actors")


class ActorService:
    """One implementation per role, sharing the policy store and the inference threads."""

    def __init__(self, registry: Any, workers: int, wait_timeout_s: float,
                 batch_window_s: float = 0.002) -> None:
        self.offload = Offload(workers, "actor-infer")
        self.policies = PolicyStore(registry, self.offload, wait_timeout_s)
        self.batcher = InferenceBatcher(self.offload, batch_window_s)
        self.actions_taken = 0

    def register(self, context: cogment.Context) -> None:
        for role in ROLES:
            context.register_actor(impl=self.impl, impl_name=role, actor_classes=[role])

    def close(self) -> None:
        self.offload.close()

    async def impl(self, session: ActorSession) -> None:
        config: pb.ActorConfig = session.config
        session.start()
        role = session.class_name
        spec = task_spec(config.task, **json.loads(config.task_options_json or "{}"))
        network = from_dict(NetworkConfig, json.loads(config.network_json or "{}"))
        # The network's shape is the model's role (an intern's weights may play the student's seat).
        policy = await self.policies.policy(config.model_id, config.role or role, spec, network,
                                            config.min_policy_version)
        rng = np.random.default_rng(config.seed)
        sigma = 0.0 if config.deterministic else float(config.exploration_sigma)
        try:
            async for event in session.all_events():
                if event.type != cogment.EventType.ACTIVE or event.observation is None:
                    continue
                message: pb.Observation = event.observation.observation
                if codec.message_role(message) != role:
                    self.batcher.idle(session, policy)
                    session.do_action(codec.idle_action())
                    continue
                observation = codec.decode_observation(message, spec)
                values = await self.batcher.act(session, policy, observation, sigma, rng)
                session.do_action(codec.encode_action(values, policy.version))
                self.actions_taken += 1
        finally:
            self.batcher.idle(session, policy)
