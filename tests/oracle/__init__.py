"""The generic oracle of the control step, for the tests only (it left ``swarm_agent/core``).

:func:`reference.reference_control_step` is the controller as first written: batched
``np.linalg.pinv`` and explicit 3x3 projectors (:mod:`.nsb`), the task functions with their
Jacobians (:mod:`.tasks`), the detour (:mod:`.detour`) and the wheel clip
(:mod:`.saturation`). It is a second text of the law, kept as an independent check of the
closed forms on random cases (``tests/test_kernel.py``, ``test_jit.py``...); the recorded
outputs (``tests/data/kernel_golden.npz``, ``kernel_golden.py``) are the first check. A
change of the law that the oracle does not follow shows here as a failed comparison: follow
it, or compare against the golden alone.
"""
