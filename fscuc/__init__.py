"""fscuc: frequency-security-constrained unit commitment with neural-network constraints."""
from __future__ import annotations

import pluggy

__version__ = "0.1.0"

#: Decorate a plugin's hook implementations with this (see :mod:`fscuc.hookspecs`).
hookimpl = pluggy.HookimplMarker("fscuc")

__all__ = ["__version__", "hookimpl"]
