"""The built-in ``local`` executor: in-process for one job, a process pool for more."""
