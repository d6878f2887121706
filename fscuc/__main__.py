from fscuc.cli import entry

entry()
