"""asscg: learned Query/Cache/Drop gating of a slow planner inside a fast-slow planning loop."""

__version__ = "0.1.0"
