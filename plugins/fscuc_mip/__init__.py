"""fscuc_mip: the built-in MILP backends ``cbc`` and ``highs`` (python-mip).

A third-party backend (a commercial solver, a remote service) implements the same
:class:`fscuc.protocols.Backend` protocol: ``new_model(name)`` returning a ``mip.Model`` and
``optimize(model, ...)`` returning the status dict.  See :mod:`fscuc_mip.plugin`.
"""
from fscuc_mip.plugin import CbcBackend, HighsBackend, MipBackend

__all__ = ["CbcBackend", "HighsBackend", "MipBackend"]
