"""Figures of the paper (Figs. 4-11) from simulation results."""

__all__: list[str] = []
