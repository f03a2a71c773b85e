"""The planner under test: the AsyncDriver-style fast-slow planner (``adapter``), its features, models and training."""
