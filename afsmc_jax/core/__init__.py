"""The closed loop, one sample per function: parameters, model, fuzzy system, controllers, integrators, options beyond the paper, the loop, metrics."""
