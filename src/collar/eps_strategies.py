"""The eps_max strategies of step 4 (paper §3.4.1): their one definition.

A module of its own, with no imports, so that the CLI can offer them without loading the
kernels. :mod:`collar.epsilon` implements them, ``sql/build_transition.sql`` validates run
requests against the same list (a test compares the two), :class:`collar.transition.TransitionParams`
stores one of them.
"""

#: what ``eps_strategy`` may be: no simplification, sigma_H given, the LR irregularity, the
#: knee of the simplification curve, a value given as ``eps_max``
STRATEGIES: tuple[str, ...] = ("none", "sigma-h", "lr-irregularity", "curve", "value")
