"""MuJoCo (gymnasium v5) scenarios of the paper's appendix.

Setting A ("undertrained"): the victim is deliberately under-trained, the target policy is
well trained, and the adversary wants the task's own (high) reward.  Setting B ("negated"):
a fully trained victim; the adversary's reward is the negated task reward and the target
policy is trained on it.  MuJoCo has no success flag, so these scenarios report no ASR.
"""

from __future__ import annotations

import gymnasium as gym


class NegatedReward(gym.RewardWrapper):
    def reward(self, reward):
        return -reward


def make_mujoco(env_id: str, negate_reward: bool = False) -> gym.Env:
    env = gym.make(env_id)
    return NegatedReward(env) if negate_reward else env
