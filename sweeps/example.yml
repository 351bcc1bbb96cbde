# Example sweep: shield on/off x two gains x three seeds, PPO, 100k steps per trial.
search: grid
max_concurrent: 2
trial:
  total_steps: 100000
  eval_episodes: 10
  compare_unshielded: false
space:
  seed: [0, 1, 2]
  algo: [ppo]
  shield: [true, false]
  alpha1: [1000.0, 2500.0]
