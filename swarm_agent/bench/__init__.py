"""Benchmarks of the house, in the operations layer (they start teams through the launcher).

:mod:`.suite` is the suite behind ``swarm bench`` and its regression guard;
:mod:`.distributed` measures the distributed runtime. docs/benchmarks.md records the figures.
"""
