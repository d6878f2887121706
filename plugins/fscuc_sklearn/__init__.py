"""fscuc_sklearn: the ``logistic`` predictor, a secure/insecure classifier (scikit-learn)."""
