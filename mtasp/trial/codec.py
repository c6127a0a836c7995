"""The protobuf boundary: task observations, actions and turn outcomes <-> ``mtasp.proto``.

This is the only module that packs arrays into, or reads them out of, the Cogment
messages. Every array has an explicit little-endian dtype and a size checked against the
task's :class:`~mtasp.tasks.base.TaskSpec`; a message that does not fit raises
:class:`CodecError` naming the field, never a reshape error deep inside numpy.

Occupancy maps travel in the learner's storage format (``mtasp.learning.maps``): the car
and obstacle channels bit-packed, the goal channel redrawn from the desired goal with the
task's :class:`~mtasp.tasks.base.MapGrid` (an all-zero channel when no goal is set).
"""

from __future__ import annotations

import numpy as np

from mtasp.learning.maps import pack_map, packed_size, unpack_map
from mtasp.learning.rewards import RewardTable
from mtasp.roles import LEARNERS
from mtasp.spec import pb
from mtasp.tasks.base import StartState, TaskObservation, TaskSpec
from mtasp.trial.turn import Mode, PhaseEnd, Role, Tick, TurnConfig, TurnOutcome

FLOAT32 = np.dtype("<f4")

ROLE_TO_PHASE: dict[Role | None, pb.Phase] = {
    "teacher": pb.PHASE_TEACHER, "student": pb.PHASE_STUDENT, "intern": pb.PHASE_INTERN, None: pb.PHASE_DONE,
}
PHASE_TO_ROLE: dict[pb.Phase, Role | None] = {phase: role for role, phase in ROLE_TO_PHASE.items()}
MODE_TO_PB: dict[Mode, pb.Mode] = {"train": pb.MODE_TRAIN, "eval": pb.MODE_EVAL, "offline": pb.MODE_OFFLINE}
PB_TO_MODE: dict[pb.Mode, Mode] = {value: mode for mode, value in MODE_TO_PB.items()}


class CodecError(ValueError):
    """A message does not match the task's spec (wrong size, missing field, unknown enum)."""


# --------------------------------------------------------------------------- arrays


def encode_array(array: np.ndarray, dtype: np.dtype = FLOAT32) -> bytes:
    """Raw little-endian bytes of ``array`` cast to ``dtype``."""
    return np.ascontiguousarray(array, dtype=dtype).tobytes()


def decode_array(data: bytes, shape: tuple[int, ...], name: str, dtype: np.dtype = FLOAT32) -> np.ndarray:
    """A writable array of ``shape`` from raw bytes; :class:`CodecError` if the size is wrong."""
    expected = int(np.prod(shape)) * dtype.itemsize
    if len(data) != expected:
        raise CodecError(f"{name}: {len(data)} bytes, expected {expected} ({dtype.name}{list(shape)})")
    return np.frombuffer(data, dtype=dtype).reshape(shape).astype(dtype.newbyteorder("="), copy=True)


def decode_goal(data: bytes, spec: TaskSpec, name: str = "goal") -> np.ndarray:
    return decode_array(data, spec.goal.shape, name)


# --------------------------------------------------------------------------- observations


def encode_state(observation: TaskObservation, spec: TaskSpec) -> pb.State:
    """The goal-free part of an observation (vector, achieved goal, packed map)."""
    state = pb.State(vector=encode_array(observation.vector),
                     achieved_goal=encode_array(observation.achieved_goal))
    if spec.occupancy_map is not None:
        if observation.occupancy_map is None:
            raise CodecError(f"task '{spec.name}' has maps but the observation has none")
        state.packed_map = pack_map(observation.occupancy_map[:2]).tobytes()
    return state


def packed_map_of(state: pb.State, spec: TaskSpec) -> np.ndarray | None:
    """The state's packed map as the learner stores it (``uint8[packed_bytes]``), or None."""
    if spec.occupancy_map is None:
        return None
    return decode_array(state.packed_map, (packed_size(spec),), "state.packed_map", np.dtype(np.uint8))


def decode_state(state: pb.State, spec: TaskSpec, desired_goal: np.ndarray | None) -> TaskObservation:
    """A :class:`TaskObservation`; the map's goal channel is drawn from ``desired_goal``."""
    occupancy = None
    packed = packed_map_of(state, spec)
    if packed is not None and spec.occupancy_map is not None:
        rows, cols = spec.map_size()
        channels = unpack_map(packed, (rows, cols))
        if desired_goal is None:
            goal_channel = np.zeros((1, rows, cols), dtype=np.uint8)
        else:
            goal_channel = spec.require_map_grid().disk(desired_goal.astype(np.float64))[None]
        occupancy = np.concatenate([channels, goal_channel], axis=0).astype(spec.occupancy_map.dtype)
    return TaskObservation(
        vector=decode_array(state.vector, spec.observation.shape, "state.vector"),
        achieved_goal=decode_array(state.achieved_goal, spec.goal.shape, "state.achieved_goal"),
        desired_goal=desired_goal,
        occupancy_map=occupancy,
    )


def encode_observation(tick: Tick, spec: TaskSpec, outcome: TurnOutcome | None = None,
                       error: str = "") -> pb.Observation:
    """The message every actor receives for ``tick`` (``outcome`` on the final one)."""
    message = pb.Observation(phase=ROLE_TO_PHASE[tick.role], step=tick.step,
                             state=encode_state(tick.observation, spec))
    if tick.observation.desired_goal is not None:
        message.desired_goal = encode_array(tick.observation.desired_goal)
    if tick.ended is not None:
        message.ended.CopyFrom(encode_phase_end(tick.ended, spec))
    if outcome is not None:
        message.outcome.CopyFrom(encode_outcome(outcome, error))
    return message


def decode_observation(message: pb.Observation, spec: TaskSpec) -> TaskObservation:
    """The acting agent's view of an observation message."""
    goal = decode_goal(message.desired_goal, spec, "desired_goal") if message.desired_goal else None
    return decode_state(message.state, spec, goal)


def message_role(message: pb.Observation) -> Role | None:
    """Whose turn an observation announces (None on the final observation)."""
    if message.phase not in PHASE_TO_ROLE:
        raise CodecError(f"phase: unknown value {message.phase}")
    return PHASE_TO_ROLE[message.phase]


def encode_phase_end(ended: PhaseEnd, spec: TaskSpec) -> pb.PhaseEnd:
    return pb.PhaseEnd(phase=ROLE_TO_PHASE[ended.role], state=encode_state(ended.observation, spec),
                       terminated=ended.terminated, truncated=ended.truncated)


# --------------------------------------------------------------------------- actions


def encode_action(values: np.ndarray, policy_version: int) -> pb.Action:
    return pb.Action(values=encode_array(values), policy_version=int(policy_version))


def idle_action() -> pb.Action:
    """What an actor sends when it is not its turn."""
    return pb.Action()


def decode_action(message: pb.Action, spec: TaskSpec) -> np.ndarray:
    """The action values; :class:`CodecError` for an empty (idle) or mis-sized action."""
    if not message.values:
        raise CodecError("action: empty (the acting actor sent an idle action)")
    return decode_array(message.values, spec.action.shape, "action.values")


# --------------------------------------------------------------------------- outcomes


def encode_outcome(outcome: TurnOutcome, error: str = "") -> pb.TrialOutcome:
    """The final record of a turn; ``error`` marks a failed trial (``complete`` false)."""
    message = pb.TrialOutcome(
        complete=not error, error=error, mode=MODE_TO_PB[outcome.mode],
        teacher_index=outcome.teacher_index, start_state=outcome.start_state.data,
        goal_valid=outcome.goal_valid, invalid_reason=outcome.invalid_reason,
        teacher_steps=outcome.steps.get("teacher", 0),
        student_attempted=outcome.attempted.get("student", False),
        student_success=outcome.success.get("student", False),
        student_steps=outcome.steps.get("student", 0),
        intern_attempted=outcome.attempted.get("intern", False),
        intern_success=outcome.success.get("intern", False),
        intern_steps=outcome.steps.get("intern", 0),
        teacher_reward=outcome.rewards.get("teacher", 0.0),
        student_reward=outcome.rewards.get("student", 0.0),
        intern_reward=outcome.rewards.get("intern", 0.0),
        learners=[ROLE_TO_PHASE[role] for role in outcome.learners],
    )
    if outcome.goal is not None:
        message.goal = encode_array(outcome.goal)
    return message


def _learner_of(phase: pb.Phase, message: pb.TrialOutcome) -> Role:
    role = PHASE_TO_ROLE.get(phase)
    if role is None or role not in LEARNERS:
        raise CodecError(f"outcome.learners: unknown phases {list(message.learners)}")
    return role


def decode_outcome(message: pb.TrialOutcome, spec: TaskSpec) -> TurnOutcome:
    """A :class:`TurnOutcome` (only roles that played get steps, success and rewards)."""
    if message.mode not in PB_TO_MODE:
        raise CodecError(f"outcome.mode: unknown value {message.mode}")
    learners = tuple(_learner_of(phase, message) for phase in message.learners)
    outcome = TurnOutcome(
        mode=PB_TO_MODE[message.mode], teacher_index=message.teacher_index, learners=learners,
        start_state=StartState(spec.name, message.start_state),
        goal=decode_goal(message.goal, spec, "outcome.goal") if message.goal else None,
        goal_valid=message.goal_valid, invalid_reason=message.invalid_reason,
    )
    if outcome.mode == "train":
        outcome.steps["teacher"] = message.teacher_steps
        outcome.rewards["teacher"] = message.teacher_reward
    for role in learners:
        outcome.attempted[role] = getattr(message, f"{role}_attempted")
        outcome.success[role] = getattr(message, f"{role}_success")
        outcome.steps[role] = getattr(message, f"{role}_steps")
        if outcome.attempted[role]:
            outcome.rewards[role] = getattr(message, f"{role}_reward")
    return outcome


# --------------------------------------------------------------------------- trial configs


def encode_env_config(task: str, turn: TurnConfig, trial: pb.TrialConfig,
                      options_json: str = "{}") -> pb.EnvConfig:
    """The environment's config for one trial running ``turn`` (its learners are the trial's actors)."""
    message = pb.EnvConfig(
        task=task, task_options_json=options_json, seed=turn.seed, mode=MODE_TO_PB[turn.mode],
        teacher_index=turn.teacher_index, teacher_steps=turn.teacher_steps,
        student_steps=turn.student_steps, alpha=turn.rewards.alpha, beta=turn.rewards.beta,
        gamma=turn.rewards.gamma, trial=trial,
    )
    if turn.given_start_state is not None:
        message.given_start_state = turn.given_start_state.data
    if turn.given_goal is not None:
        message.given_goal = encode_array(turn.given_goal)
    return message


def decode_env_config(message: pb.EnvConfig, learners: tuple[Role, ...], spec: TaskSpec) -> TurnConfig:
    """The :class:`TurnConfig` of a trial whose goal-conditioned actors are ``learners``.

    Raises :class:`CodecError` (or the ``ValueError`` of :class:`TurnConfig`) for a bad config.
    """
    if message.mode not in PB_TO_MODE:
        raise CodecError(f"env config mode: unknown value {message.mode}")
    mode = PB_TO_MODE[message.mode]
    offline = mode == "offline"
    return TurnConfig(
        mode=mode, seed=int(message.seed), teacher_steps=message.teacher_steps,
        student_steps=message.student_steps, learners=learners, teacher_index=message.teacher_index,
        rewards=RewardTable(alpha=message.alpha, beta=message.beta, gamma=message.gamma),
        given_start_state=StartState(message.task, message.given_start_state) if offline else None,
        given_goal=decode_goal(message.given_goal, spec, "given_goal") if offline else None,
    )
