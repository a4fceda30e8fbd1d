"""Benchmarks of the house, in the operations layer (they start teams through the launcher).

:mod:`.suite` is the suite behind ``swarm bench`` and its regression guard;
:mod:`.distributed` measures the distributed runtime; :mod:`.ab_core` times an older tree's
control step against this one's on the same inputs in one process; :mod:`.numpy_calls`
counts the numpy calls of the team step by function and kind. docs/benchmarks.md records the figures.
"""
