"""Studies built on the loop: sampling and Monte-Carlo sweeps, gradient-based tuning."""
