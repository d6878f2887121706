"""fscuc_losses: training losses for torch nadir predictors (paper eqs. 9-12, plus pinball)."""
