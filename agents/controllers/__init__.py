"""Controllers that learn nothing: the PID with its static feedforward and tuned gains
(:mod:`.baselines`, :mod:`.tune_pid`, ``pid_gains.yml``), maximum pressure, the adaptive
PID with its online plant estimate (:mod:`.adaptive`), and the NMPC reference
(:mod:`.nmpc`)."""
