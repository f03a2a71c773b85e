"""The nuPlan-like closed-loop world: highway-env scenes, recorded states, a simulator-free map and the nuPlan score."""
