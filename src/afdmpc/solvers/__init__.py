"""Solvers of the per-step problems: the tracking QP, the relaxation (14), Algorithm 1, refinement."""
