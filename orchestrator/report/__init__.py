"""What a run leaves: result files, metrics, plots, the timing report."""
