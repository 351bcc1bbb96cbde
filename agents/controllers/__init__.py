"""Controllers that learn nothing: the PID with its static feedforward and tuned gains
(:mod:`.baselines`, :mod:`.tune_pid`, ``pid_gains.yml``), maximum pressure, and the NMPC
reference (:mod:`.nmpc`)."""
