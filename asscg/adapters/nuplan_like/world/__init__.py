"""The closed-loop simulated world (highway-env based): scenes, traffic, the ego, recorded states, observations."""
