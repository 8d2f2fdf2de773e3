"""Figures of results; they draw what results hold and compute nothing."""
