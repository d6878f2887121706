"""fscuc_baselines: static frequency-security rules to compare the learned predictors with."""
