"""The unit-commitment MILP with embedded frequency-security predictors."""
