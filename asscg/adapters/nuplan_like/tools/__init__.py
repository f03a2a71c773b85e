"""Tools over the benchmark: split building, episode rescoring, the fixed-schedule grid, intervals, rendering."""
