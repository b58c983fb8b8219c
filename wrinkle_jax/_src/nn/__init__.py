"""Learned scorers on top of the wrinkledness measure (issue 7): features, an NNX module, a scorer."""
