# Written by python -m agents.controllers.tune_pid --write: grid search under the
# shield on the tuning targets (5 episodes, seeds 200000+i).
# Units per unit stretch: kp in Pa, ki in Pa/s, kd in Pa*s.
kp: 40000.0
ki: 0.0
kd: 0.0
tuning_rmse: 0.12607982320310768
grid:
  kp:
  - 0.0
  - 5000.0
  - 10000.0
  - 20000.0
  - 40000.0
  - 80000.0
  - 160000.0
  ki:
  - 0.0
  - 10000.0
  - 30000.0
  - 100000.0
  - 300000.0
  kd:
  - 0.0
  - 100.0
  - 300.0
  - 1000.0
  - 3000.0
