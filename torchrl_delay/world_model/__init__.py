"""The GRU world model (issue 4): module, data, training."""
