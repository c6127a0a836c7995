"""Networks from specs, the inference Policy, and weights as safetensors."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mtasp.config import NetworkConfig
from mtasp.learning.maps import block_or, network_maps, pooled_goal_disks
from mtasp.learning.networks import RunningNormalizer, input_sizes, make_networks, map_block
from mtasp.learning.policy import Policy
from mtasp.tasks.base import TaskObservation
from tests.learning.test_replay import DRIVING
from tests.learning.toy import ToyTask, toy_spec

SMALL = NetworkConfig(hidden_sizes=(32,), map_channels=(4, 8), map_features=16)


@pytest.mark.parametrize(("spec", "role", "sizes"), [
    (toy_spec(), "teacher", (4, 0)), (toy_spec(), "student", (6, 0)), (toy_spec(), "intern", (6, 0)),
    (DRIVING, "teacher", (6, 2)), (DRIVING, "student", (8, 3)),
])
def test_inputs_by_role(spec, role: str, sizes: tuple[int, int]) -> None:
    """Teachers see no goal (neither in the vector nor as a map channel)."""
    assert input_sizes(spec, role) == sizes
    policy, critic = make_networks(spec, role, SMALL)
    vector = torch.zeros(5, sizes[0])
    maps = torch.zeros(5, sizes[1], 15, 15) if sizes[1] else None  # pooled 5x5 by default
    assert policy(vector, maps).shape == (5, 2)
    q1, q2 = critic(vector, maps, torch.zeros(5, 2))
    assert q1.shape == q2.shape == (5,)


@pytest.mark.parametrize("encoder", ["pooled", "cnn"])
def test_map_encoder_sees_the_map(encoder: str) -> None:
    """Moving one occupied cell changes the output: pooling keeps the information."""
    torch.manual_seed(0)
    config = NetworkConfig(map_encoder=encoder, map_channels=(8, 8))
    policy, _ = make_networks(DRIVING, "teacher", config)
    full = np.zeros((2, 2, 75, 75), np.uint8)
    full[0, 1, 10, 10] = 1
    full[1, 1, 60, 60] = 1
    maps = torch.from_numpy(network_maps(DRIVING, map_block(config), full, None)).float()
    assert maps.shape == ((2, 2, 15, 15) if encoder == "pooled" else (2, 2, 75, 75))
    assert maps.sum() == 2  # each cell survives pooling
    out = policy(torch.zeros(2, 6), maps)
    assert not torch.allclose(out[0], out[1])
    with pytest.raises(ValueError, match="unknown role"):
        make_networks(DRIVING, "coach", SMALL)


@pytest.mark.parametrize("block", [1, 4, 5, 7])
def test_pooled_goal_disks_equal_pooling_the_drawn_disk(block: int) -> None:
    goals = np.random.default_rng(0).uniform(-12, 12, (300, 2))
    expected = block_or(DRIVING.map_grid.disk(goals), block)
    np.testing.assert_array_equal(pooled_goal_disks(DRIVING.map_grid, goals, block), expected)
    full = (np.random.default_rng(1).random((3, 2, 75, 75)) < 0.01).astype(np.uint8)
    pooled = block_or(full, block)
    for r, c in zip(*np.nonzero(full[0, 0]), strict=True):  # every occupied cell lands in its block
        assert pooled[0, 0, r // block, c // block] == 1


def test_running_normalizer_standardises_and_travels_with_the_weights() -> None:
    norm = RunningNormalizer(3, clip=5.0)
    rng = np.random.default_rng(0)
    for _ in range(4):  # in chunks: the parallel update must match the full-batch statistics
        norm.update(torch.from_numpy(rng.normal([1, -2, 10], [0.1, 3, 0.5], (500, 3))))
    x = torch.from_numpy(rng.normal([1, -2, 10], [0.1, 3, 0.5], (2000, 3))).float()
    z = norm(x)
    assert torch.allclose(z.mean(0), torch.zeros(3), atol=0.1)
    assert torch.allclose(z.std(0), torch.ones(3), atol=0.1)
    assert {"mean", "var", "count"} <= set(norm.state_dict())


def test_policy_actions_are_clipped_to_the_task_bounds() -> None:
    policy = Policy(DRIVING, "student", SMALL)
    obs = TaskObservation(np.zeros(6, np.float32), np.zeros(2, np.float32), np.array([3.0, 4.0], np.float32),
                          np.zeros((3, 75, 75), np.uint8))
    rng = np.random.default_rng(0)
    actions = np.stack([policy.act(obs, explore_sigma=5.0, rng=rng) for _ in range(200)])
    assert actions.shape == (200, 2)
    assert actions[:, 0].min() >= 0.0
    assert actions[:, 0].max() <= 1.0
    assert actions[:, 1].min() >= -0.6
    assert actions[:, 1].max() <= 0.6
    assert {0.0, 1.0} <= set(np.round(actions[:, 0], 6))  # noise this large does hit both bounds
    deterministic = [policy.act(obs, 0.0, rng) for _ in range(2)]
    np.testing.assert_array_equal(*deterministic)


def test_policy_bytes_round_trip_with_version() -> None:
    task = ToyTask()
    task.reset(0)
    obs = task.observe()
    torch.manual_seed(1)
    source = Policy(task.spec, "student", SMALL)
    source.version = 7
    torch.manual_seed(2)
    target = Policy(task.spec, "intern", SMALL)  # students' weights fit interns
    assert not np.array_equal(source.act(obs, 0.0, None), target.act(obs, 0.0, None))
    data = source.to_bytes()
    assert data[8:9] == b"{"  # a safetensors header, not a pickle
    target.load_bytes(data)
    assert target.version == 7
    np.testing.assert_array_equal(source.act(obs, 0.0, None), target.act(obs, 0.0, None))
    with pytest.raises(ValueError, match="not a teacher policy"):
        Policy(task.spec, "teacher", SMALL).load_bytes(data)


def _learner_after_one_rollout(task: ToyTask, hindsight: str = "none"):
    """A learner after observing one rollout of ``task`` (maps pooled 4x4), and the rollout."""
    from mtasp.config import MTASPConfig, load_config
    from mtasp.learning.learner import MTASPLearner
    from mtasp.learning.loop import collect_rollout

    overrides = ["task=toy-map", "network.map_pool=4", f"buffer.hindsight={hindsight}"]
    config = load_config(MTASPConfig, None, overrides)
    learner = MTASPLearner(task.spec, config, success_fn=task.is_success)
    policies = {name: Policy(task.spec, a.role, config.network) for name, a in learner.agents.items()}
    rollout = collect_rollout(task, policies["teacher/0"], policies["student"], config.curriculum, seed=1,
                              rng=np.random.default_rng(0), explore_sigma=0.5)
    learner.observe(rollout)
    return learner, rollout


def _student_after_one_rollout(task: ToyTask):
    learner, rollout = _learner_after_one_rollout(task)
    return learner.agents["student"], rollout


def test_actor_and_learner_see_the_same_map_input() -> None:
    """Policy.act's input for an observation == the learner's input for the stored transition
    (pooled maps) == its input for the same state's full map."""
    from mtasp.learning.policy import observation_inputs

    task = ToyTask(with_map=True)
    student, rollout = _student_after_one_rollout(task)
    stored = student.buffer.contents()
    assert "map" not in stored   # a pooling buffer keeps the pooled maps only
    assert "pooled_map" in stored
    cached, = student.map_inputs(stored, ("map",), stored["goal"])
    full = {"map": rollout.student.maps[:len(stored["goal"])]}  # no hindsight: the attempt's states in order
    uncached, = student.map_inputs(full, ("map",), stored["goal"])
    assert torch.equal(cached, uncached)
    task.restore(rollout.start_state)
    task.set_goal(rollout.goal)
    _, first = observation_inputs(task.spec, "student", task.observe(), block=4)
    assert torch.equal(first[0], cached[0])


def test_a_minibatch_reads_both_maps_from_the_pooled_cache(monkeypatch: pytest.MonkeyPatch) -> None:
    """With the cache stored, neither the map nor the next map is pooled again at update time
    (the next map's cache was once looked up under another name and pooled every minibatch)."""
    from mtasp.learning import agents

    student, rollout = _student_after_one_rollout(ToyTask(with_map=True))
    stored = student.buffer.contents()
    rows = len(stored["goal"])      # no hindsight: the attempt's states in order
    full = {"map": rollout.student.maps[:rows], "next_map": rollout.student.maps[1:rows + 1]}
    expected = student.to_batch({**{k: v for k, v in stored.items() if "pooled" not in k}, **full})

    def no_pooling(*_: object) -> None:
        raise AssertionError("a cached map was pooled again")

    monkeypatch.setattr(agents, "block_or", no_pooling)
    batch = student.to_batch(stored)
    assert torch.equal(batch.maps, expected.maps)
    assert torch.equal(batch.next_maps, expected.next_maps)


def test_each_phase_is_pooled_once_and_every_buffer_keeps_its_states_pooled_maps(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """With 4 "future" hindsight copies a state's map is in the student's buffer 10 times; the
    learner pools each phase's states once. Every buffer keeps the pooled maps of its rows'
    states, in place of the full ones."""
    from mtasp.learning import agents
    from mtasp.learning.maps import pool_packed

    pooled_rows: list[int] = []

    def counting(spec, block, packed):
        pooled_rows.append(len(packed))
        return pool_packed(spec, block, packed)

    monkeypatch.setattr(agents, "pool_packed", counting)
    task = ToyTask(with_map=True)
    learner, rollout = _learner_after_one_rollout(task, hindsight="future")
    assert pooled_rows == [len(rollout.teacher.maps), len(rollout.student.maps)]
    assert len(learner.agents["student"].buffer) > 4 * rollout.student.steps  # the copies are there

    learner, rollout = _learner_after_one_rollout(task)   # no hindsight: a buffer's rows are states in order
    for buffer, phase in ((learner.agents["student"].buffer, rollout.student),
                          (learner.agents["teacher/0"].buffer, rollout.teacher),
                          (learner.demos, rollout.teacher)):
        stored = buffer.contents()
        assert not {"map", "next_map"} & set(stored)
        states = pool_packed(task.spec, 4, phase.maps)
        rows = len(stored["pooled_map"])
        assert np.array_equal(stored["pooled_map"], states[:rows])
        assert np.array_equal(stored["next_pooled_map"], states[1:rows + 1])


def test_a_vector_only_learner_on_a_map_task_keeps_no_maps() -> None:
    """``map_encoder: none``: the networks, the policy and every buffer see the task as a vector
    task; the observations' maps (and the phases' recorded ones) are ignored, not an error."""
    from mtasp.config import MTASPConfig, load_config
    from mtasp.learning.learner import MTASPLearner
    from mtasp.learning.loop import collect_rollout
    from mtasp.learning.networks import network_spec

    task = ToyTask(with_map=True)
    config = load_config(MTASPConfig, None, ["task=toy-map", "network.map_encoder=none", "td3.batch_size=8"])
    assert network_spec(task.spec, config.network).occupancy_map is None
    assert network_spec(task.spec, NetworkConfig()) is task.spec
    learner = MTASPLearner(task.spec, config, success_fn=task.is_success)
    policies = {name: Policy(task.spec, a.role, config.network) for name, a in learner.agents.items()}
    for name, agent in learner.agents.items():
        assert agent.td3.policy.encoder.map_encoder is None
        assert policies[name].net.encoder.map_encoder is None
    rollout = collect_rollout(task, policies["teacher/0"], policies["student"], config.curriculum, seed=1,
                              rng=np.random.default_rng(0), explore_sigma=0.5)
    assert rollout.student.maps is not None        # the task drew its maps...
    learner.observe(rollout)
    for buffer in (*(a.buffer for a in learner.agents.values()), learner.demos):
        assert len(buffer)
        assert not {"map", "next_map", "pooled_map", "pooled_next_map"} & set(buffer.contents())
    metrics = learner.update()                      # ...and the learner trains without them
    assert learner.counters["student_updates"] > 0
    assert np.isfinite(metrics["student/critic_loss"])


def test_a_vector_only_run_builds_its_map_tasks_without_maps() -> None:
    from mtasp.config import MTASPConfig, load_config
    from mtasp.learning.loop import task_options

    def options(*overrides: str) -> dict[str, str | bool]:
        return task_options(load_config(MTASPConfig, None, list(overrides)))

    assert options("task=driving-racetrack", "network.map_encoder=none") == {"maps": False}
    assert options("task=driving-racetrack") == {}
    assert options("task=fetch-reach", "network.map_encoder=none") == {}   # no map to skip
    # the simulation settings reach every simulator of the run, maps or not
    assert options("task=driving-block", "simulation.static_bodies=rigid") == {"static_bodies": "rigid"}
    assert options("task=driving-block", "simulation.static_bodies=rigid", "network.map_encoder=none") == {
        "static_bodies": "rigid", "maps": False}
