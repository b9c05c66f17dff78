"""Defense plugins: how a victim is trained (``ppo``; later ``sa-ppo``, ``tdrt``, ...)."""

from harness.registry import register_defense

register_defense("ppo", "harness.defenses.ppo:PPODefense",
                 "SB3 PPO, [256, 256] MLP, observation normaliser fitted in training (no defense)")
