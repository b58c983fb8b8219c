"""Learned scorers on top of the wrinkledness measure: features, an NNX module, a scorer."""
