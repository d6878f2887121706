"""System model: case files, the operating-point sampler, the UC day and eq. (2) features."""
