"""The closed loop, one sample per function: parameters, model, fuzzy system, controllers, integrators, the options
beyond the paper, the loop, its solution and metrics, batches, the step-size limit."""
