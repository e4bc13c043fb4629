"""Independent re-derivations of the model, kept as test oracles; not the library's API.

* :mod:`.constrained`: the 18-coordinate constrained form (3.10)-(3.12) and its numerical
  reduction (section 3.4), against which the reduced dynamics of ``stance_jax.model.full`` and
  its unit torques are checked (``tests/test_dynamics.py``);
* :mod:`.thesis_appendix_c`: the thesis' hand linearisation (Appendix C) rebuilt literally from
  its Appendix D code, which settles where it differs from
  ``stance_jax.analysis.linear.state_space`` (``tests/test_linear_thesis.py``,
  ``docs/linearisation.md``).

Use :mod:`stance_jax.model` and :mod:`stance_jax.analysis.linear` for analysis.
"""

from . import constrained as constrained
from . import thesis_appendix_c as thesis_appendix_c
