"""The unit-commitment MILP with embedded frequency-security predictors (docs/milp.md).

Where things are, top down (a module imports only modules below it):

- ``solve``: ``solve_uc`` and ``export_model``; builds the solve, picks the formulation
  from ``STRATEGIES``.
- formulations: ``embedded`` (``tight``, ``paper``), ``branch_check`` (``check``), ``lazy``
  (``check-lazy``, multi-input features).
- what they share: ``context`` (``UCSolve``: settings, ``deadline``, backend, ``record``),
  ``incumbent`` (the heuristic start and the shed cap), ``rounds`` (root cutting loop),
  ``polish``, ``copy_values``, ``master`` (the branch-and-check master), ``repair``,
  ``record`` (``SolveInfo``, ``Solution`` assembly), ``backend`` (LP relaxation).
- building blocks: ``build`` (a fresh model: UC and copies), ``uc`` (eq. 1), ``embed``
  (eqs. 5-8 pieces), ``embed_tight``, ``embed_paper``, ``shared_neurons``,
  ``cap_table`` (check's exact intervals), ``cap_certified`` (the same beyond 12 units,
  cuts certified by ``certify``'s MILPs), ``headroom_caps`` (certified rows for check-lazy
  beyond 12 units), ``lazy_copies``, ``trips``, ``hull``, ``start``,
  ``pins`` (hours fixed to a simulator-verified point, ``[uc] pinned``).
- bounds: ``bounds`` (LP/interval bounds over an hour), ``kinks`` (exact along one input),
  ``envelopes`` (envelope cuts), ``copy_bounds`` (a tight copy's exact bounds), ``lp``.
- ``settings`` (``[uc]`` declared; ``UCSettings``) and ``deadline`` (every time share).
"""
