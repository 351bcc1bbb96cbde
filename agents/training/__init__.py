"""A training run and what it is made of: ``python -m agents.training.run`` (``train.py``), its
configuration (:mod:`.config`), the algorithms and hyperparameters (:mod:`.factory`,
``hyperparams.yml``), callbacks, checkpoints and the output folder's rules, the SB3 adapter of
the batched environment (:mod:`.vec_env`), the residual action, PPO-Lagrangian, rl-zoo3's files
(:mod:`.rl_zoo`, ``zoo/``) and Ray sweeps (:mod:`.sweep`)."""
