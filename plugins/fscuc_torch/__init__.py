"""fscuc_torch: the ``mlp`` predictor, a ReLU network regressing the nadir (paper Section 2)."""
