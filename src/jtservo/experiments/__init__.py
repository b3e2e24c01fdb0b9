"""The paper's experiments, run end to end on the simulated K-1607 through every process."""
