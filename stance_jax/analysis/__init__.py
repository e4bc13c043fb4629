"""Analysis of the models and their trajectories.

* :mod:`.linear`: the ``jax.jacfwd`` state space of any model (3.18)-(3.19), modes, stability,
  balanced reduction, the thesis stability table, step responses;
* :mod:`.frequency_domain`: frequency responses, transfer functions, the pseudo-open-loop (3.21)
  and gain and phase margins of a linear system or loop;
* :mod:`.closed_loop`: the loop under ``DelayedPD`` with the exact delay: margins, critical delay
  and K_p, elasticities;
* :mod:`.simulation_metrics`: scalar metrics of one simulated trajectory and of its
  linearisation (the variables of a sweep);
* :mod:`.sway_metrics`: sway metrics of a 1-D angle trace (Prieto et al. 1996);
* :mod:`.frf`: nonparametric closed-loop frequency responses to a periodic stimulus (joint
  input-output and direct plant estimates, confidence bands) and a state-space model's response
  with its delta-method band.

Nothing is imported here: ``stance_jax.simulate`` imports :mod:`.linear` and
:mod:`.simulation_metrics` imports ``stance_jax.simulate``.
"""
