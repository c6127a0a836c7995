# FetchReach, the second table of issue 10: the curriculum configs of ../fetchreach/spec.yaml
# with hindsight relabelling on (buffer.hindsight=future, 4 relabelled copies), against
# TD3+HER without curriculum: the comparison a user would actually face.
#   mtasp experiment run docs/results/fetchreach-her/spec.yaml --jobs 2
# Everything else as ../fetchreach/spec.yaml: the same base, updates per episode, evaluation
# goals (eval_seed) and reported seeds. Cut to fit one sitting of 2 cores after the first
# table, fixed before it ran: 60 episodes (hindsight learns in tens of episodes) and N in
# {1, 4, 16} (ASP, the paper's N = 4, the most); N = 2 and 8 can be added here and the grid resumed.
name: fetchreach-her
preset: fetch-reach
set:
  - buffer.hindsight=future
  - curriculum.episodes=60
  - curriculum.teacher_steps=5     # the config default; the preset's 50 put 91% of goals outside the goal box (tuning seed 101)
  - curriculum.eval_every=10
  - curriculum.eval_episodes=100
  - curriculum.eval_seed=20261215
  - checkpoint.every=10
goals_per_episode: 16
seeds: [1, 2, 3, 4, 5]
tuning_seeds: [101, 102]
configs:
  - {name: N1-her, teachers: 1}
  - {name: N4-her, teachers: 4}
  - {name: N16-her, teachers: 16}
  - {name: TD3-HER, baseline: no_curriculum}
