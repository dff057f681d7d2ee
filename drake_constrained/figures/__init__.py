"""Figures (matplotlib, Agg): index maps, Pareto fronts, paths, time series."""
