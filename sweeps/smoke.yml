# A sweep to try first (a few minutes on 2 cores): shield on/off, one seed, PPO, 4,096 steps per
# trial. The same format as example.yml (soft-tube-sweep --help lists every key).
search: grid
max_concurrent: 2
trial:
  total_steps: 4096
  eval_episodes: 2
  compare_unshielded: false
space:
  seed: [0]
  algo: [ppo]
  shield: [true, false]
