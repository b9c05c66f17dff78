"""Defense plugins: how a victim is trained (``ppo``, ``tdrt``, ``sa-ppo``, ``atla-ppo``, ``pa-atla-ppo``,
``wocar-ppo``, ``rad-ppo``)."""

from pathlib import Path

from harness.core.registry import papers, register_defense

PAPERS = papers(Path(__file__).with_name("papers.toml"))

register_defense(
    "ppo",
    "harness.defenses.ppo:PPODefense",
    "SB3 PPO, [256, 256] MLP, observation normaliser fitted in training (no defense)",
    metadata=PAPERS["ppo"],
)
register_defense(
    "tdrt",
    "harness.defenses.smoothing:TDRTDefense",
    "TDRT-PPO (paper): PPO + λ·mean γ^t max-KL smoothing, favouring early timesteps",
    metadata=PAPERS["tdrt"],
)
register_defense(
    "sa-ppo",
    "harness.defenses.smoothing:SAPPODefense",
    "SA-PPO: PPO + λ·mean max-KL smoothing with uniform weights",
    metadata=PAPERS["sa-ppo"],
)
register_defense(
    "atla-ppo",
    "harness.defenses.atla:ATLADefense",
    "ATLA-PPO: PPO trained against an adversary (SA-RL style, on M̂) that trains against it, 1:1",
    metadata=PAPERS["atla-ppo"],
)
register_defense(
    "pa-atla-ppo",
    "harness.defenses.atla:PAATLADefense",
    "PA-ATLA-PPO: ATLA with a PA-AD adversary (director + PGD actor), plus the SA regulariser",
    metadata=PAPERS["pa-atla-ppo"],
)
register_defense(
    "wocar-ppo",
    "harness.defenses.worst_case:WorstCaseDefense",
    "WocaR-PPO: PPO + worst-case critic Q̲ (IBP action set, PGD min) in the advantage, importance-weighted SA reg",
    metadata=PAPERS["wocar-ppo"],
)
register_defense(
    "rad-ppo",
    "harness.defenses.worst_case:WorstCaseDefense",
    "RAD-PPO: PPO − w·norm(CCER), a regret network on top of the worst-case critic",
    metadata=PAPERS["rad-ppo"],
)
