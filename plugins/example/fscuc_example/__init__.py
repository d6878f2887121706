"""fscuc-example: a complete fscuc plugin distribution (see fscuc's docs/plugins.md).

* :mod:`fscuc_example.sfr` -- the ``sfr`` simulator (single-machine-equivalent frequency
  response, closed form or scipy ODE);
* :mod:`fscuc_example.huber` -- the ``huber`` loss for torch predictors;
* :mod:`fscuc_example.skmlp` -- the ``sk-mlp`` predictor (scikit-learn ``MLPRegressor``
  exported as an exact ReLU network).

Each module is one plugin, registered in the ``fscuc`` entry-point group by pyproject.toml.
The package imports only :mod:`fscuc.api` from fscuc (checked by fscuc's test suite).
"""
