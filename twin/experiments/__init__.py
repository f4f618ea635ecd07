"""Experiments: the paper's comparison and ablation as a grid of runs, run in parallel, written up."""
