"""Architecture-agnostic gate library. Nothing in ``asscg.core`` knows about driving."""
