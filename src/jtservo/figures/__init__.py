"""Figures drawn from run data (matplotlib, Agg backend, PNG)."""
