# FetchReach, the paper's R1-R3 under fair budgets (issue 10): the grid of
#   mtasp experiment run docs/results/fetchreach/spec.yaml --jobs 2
# Every config gets the same base (the fetch-reach preset, the paper's setting without
# hindsight), N * m = 16 goals per episode, 100 student (and intern) updates per episode and
# 25 teacher updates per goal whatever N, and the same 100 evaluation goals (eval_seed: a
# seed namespace of its own, the same for every config and seed, never a training stream).
# Nothing here was tuned on the reported seeds or on the evaluation goals: every value is the
# preset's or the config default; tuning, if any, goes on tuning_seeds only.
name: fetchreach
preset: fetch-reach
set:
  - buffer.hindsight=none
  - curriculum.episodes=150
  - curriculum.teacher_steps=5     # the config default; the preset's 50 put 91% of goals outside the goal box (tuning seed 101)
  - curriculum.eval_every=10
  - curriculum.eval_episodes=100
  - curriculum.eval_seed=20261215
  - checkpoint.every=10          # a killed cell loses at most 10 episodes
goals_per_episode: 16
seeds: [1, 2, 3, 4, 5]
tuning_seeds: [101, 102]
configs:
  - {name: N1, teachers: 1, set: [curriculum.train_intern=true]}
  - {name: N2, teachers: 2, set: [curriculum.train_intern=true]}
  - {name: N4, teachers: 4, set: [curriculum.train_intern=true]}
  - {name: N8, teachers: 8, set: [curriculum.train_intern=true]}
  - {name: N16, teachers: 16, set: [curriculum.train_intern=true]}
  - {name: no-curriculum, baseline: no_curriculum}
  - {name: random-policy, baseline: random_policy}
  - {name: oracle, baseline: oracle}     # the ceiling: a straight reach at the goal (mtasp.tasks.oracle)
  - {name: N1-offline, offline_from: N1}
  - {name: N8-offline, offline_from: N8}
