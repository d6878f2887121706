"""fscuc_andes: the ``andes`` simulator, a full-order reference for the frequency labels.

Runs ANDES 2 (GENROU machines, governors, exciters, stabilisers, AC network, a frequency
meter on every bus) on its ``ieee39/ieee39_full`` or ``wecc/wecc_full`` case (whichever has
the System's buses and units) with the fscuc System's units, governors, wind and load written
over it, trips the lost unit and returns
:class:`fscuc.types.Labels`.  ANDES is optional (``pip install 'fscuc[andes]'``): this package
imports without it, and the simulator says how to install it when used.

Entry point: ``andes = "fscuc_andes.plugin"`` in the ``fscuc`` group.
"""
from fscuc_andes.plugin import AndesSimulator

__all__ = ["AndesSimulator"]
