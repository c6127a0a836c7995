"""Rewards (aggregation, routing, past ticks) and messages, between real SDK components."""

from __future__ import annotations

from tests.embedded.orchestrator.support import actor, control, events, run_trial, samples, trial_params

ENV_SCRIPT = {
    "rewards": [
        {"at": 0, "to": ["t1"], "value": 2.0, "confidence": 1.0},
        {"at": 0, "to": ["*"], "value": 1.0, "confidence": 1.0},
        {"at": 0, "to": ["teacher.*"], "value": 4.0, "confidence": 3.0},
        {"at": 0, "to": ["student.s1"], "value": 5.0, "confidence": 0.0},
        {"at": 0, "to": ["nobody"], "value": 9.0},
        {"at": 2, "to": ["*"], "value": 8.0, "tick_id": 0},  # a past tick: datalog only
    ],
    "messages": [{"at": 0, "to": ["s1"]}],
}
S1_SCRIPT = {
    "rewards": [{"at": 1, "to": ["teacher.t2"], "value": 7.0, "confidence": 1.0}],
    "messages": [{"at": 0, "to": ["env", "teacher.*"]}],
}


def _rewards_by_tick(actor_events):
    return {r[0]: r for e in actor_events for r in e["rewards"]}


def test_rewards_and_messages_are_routed(orchestrator, app):
    actors = [actor("t1", "teacher", app.endpoint), actor("t2", "teacher", app.endpoint),
              actor("s1", "student", app.endpoint, script=S1_SCRIPT)]
    params = trial_params(app.endpoint, actors, env_script=ENV_SCRIPT, max_steps=3, datalog=app.endpoint,
                          nb_buffered_ticks=5)
    control(orchestrator, lambda c, _: run_trial(c, params, "routing"))

    t1, t2, s1 = (events(app, "routing", name) for name in ("t1", "t2", "s1"))
    # value = sum(v * c) / sum(c) over the sources with c > 0
    assert _rewards_by_tick(t1)[0][1] == 3.0
    assert _rewards_by_tick(t2)[0][1] == 3.25
    assert _rewards_by_tick(s1)[0][1] == 1.0
    assert sorted(src[0] for src in _rewards_by_tick(t1)[0][2]) == ["env", "env", "env"]
    assert _rewards_by_tick(t2)[1] == [1, 7.0, [["s1", 7.0, 1.0]]]
    # the past-tick reward (sent at tick 2 for tick 0) reaches no actor
    assert all(r[1] != 8.0 for e in t1 + t2 + s1 for r in e["rewards"])
    # rewards arrive before the observation of the next tick, in the same event stream order
    kinds = [("reward" if e["rewards"] else e["tick"]) for e in t1 if e["rewards"] or e["tick"] is not None]
    assert kinds[:4] == [0, "reward", 1, 2]

    assert [m for e in s1 for m in e["messages"]] == [[0, "env", "s1", "env@0"]]
    assert [m for e in t1 for m in e["messages"]] == [[0, "s1", "t1", "s1@0"]]
    assert [m for e in t2 for m in e["messages"]] == [[0, "s1", "t2", "s1@0"]]
    env = events(app, "routing", "env")
    assert [m for e in env for m in e["messages"]] == [[0, "s1", "env", "s1@0"]]
    assert [a[2] for a in next(e for e in env if e["actions"])["actions"]] == ["t1:0", "t2:0", "s1:0"]

    logged = samples(app, "routing")
    sample0 = logged[0]
    # the past-tick reward is logged in the sample of its tick, still buffered (nb_buffered_ticks=5)
    assert [0, "*", [["env", 8.0, 1.0]]] in sample0["rewards"]
    assert [-1, "t1", [["env", 2.0, 1.0]]] in sample0["rewards"]
    assert ["env", "s1"] in [m[1:] for m in sample0["messages"]]
    assert ["s1", "env"] in [m[1:] for m in sample0["messages"]]
    assert ["s1", "teacher.*"] in [m[1:] for m in sample0["messages"]]  # logged as sent
    assert [a[1] for a in sample0["actions"]] == ["t1:0", "t2:0", "s1:0"]
