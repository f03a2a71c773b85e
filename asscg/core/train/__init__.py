"""Gate training: Stage I supervised fine-tuning on the best fixed schedule (``sft``), Stage II compute-aware
offline RL from logged behaviour rollouts (``rl``: GRPO, and PPO for comparison)."""

from .rl import RLConfig, RLStats, train_rl
from .sft import SFTConfig, SFTStats, best_schedule_labels, train_sft

__all__ = ["RLConfig", "RLStats", "SFTConfig", "SFTStats", "best_schedule_labels", "train_rl", "train_sft"]
