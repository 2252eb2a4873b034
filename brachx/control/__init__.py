"""Controllers of the full model and of the swing model.

:mod:`~brachx.control.pd` (paper Eq. 7 and the reference interpolant),
:mod:`~brachx.control.grasp` (the scripted hook grasp), :mod:`~brachx.control.brachiation`
(the swing / hold / release state machine) and :mod:`~brachx.control.plans` (per-episode
plans for PD, solved by :mod:`brachx.trajopt`).
"""
