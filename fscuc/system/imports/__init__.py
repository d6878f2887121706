"""``fscuc case import``: a case file from PSS/E (.raw + .dyr), MATPOWER (.m) or ANDES (.xlsx)
files, read by ANDES' parsers (:mod:`~fscuc.system.imports.importer` is the entry point)."""
