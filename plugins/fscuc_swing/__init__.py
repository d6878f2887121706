"""fscuc_swing: the built-in ``swing`` simulator.

A batched multi-machine swing-equation model of the loss of one unit: Kron-reduced DC network
to the machines' internal nodes, TGOV1-like governors with output limits, frequency-dependent
loads and optional wind synthetic inertia / droop.  It labels each operating point with the
minimum bus frequency (the paper's nadir label), COI nadir, RoCoF and quasi-steady-state
frequency.  Registered through the ``fscuc`` entry-point group (``fscuc_swing.plugin``); read
it as the example of a simulator plugin.
"""
from fscuc_swing.plugin import SwingSimulator

__all__ = ["SwingSimulator"]
