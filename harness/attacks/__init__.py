"""Attack plugins (paper Table 1).  Each declares its access model and knowledge."""

from pathlib import Path

from harness.core.registry import AccessModel, papers, register_attack

PAPERS = papers(Path(__file__).with_name("papers.toml"))

register_attack(
    "random",
    "harness.attacks.random:RandomAttack",
    "uniform noise in the ε-ball (the paper's random baseline)",
    access=AccessModel.NO_BOX,
    knowledge="none",
    version="2",
    metadata=PAPERS["random"],
)  # 2: per-episode noise streams
register_attack(
    "targeted-pgd",
    "harness.attacks.targeted_pgd:TargetedPGDAttack",
    "30 sign steps of ε/30 pulling the victim's action to the target policy's (batched)",
    access=AccessModel.WHITE_BOX,
    knowledge="target policy",
    metadata=PAPERS["targeted-pgd"],
)
register_attack(
    "sa-rl",
    "harness.attacks.sa_rl:SARLAttack",
    "adversary policy trained by PPO on M̂ with the adversary task's reward",
    access=AccessModel.BLACK_BOX,
    knowledge="adversary reward",
    metadata=PAPERS["sa-rl"],
)
register_attack(
    "pa-ad",
    "harness.attacks.pa_ad:PAADAttack",
    "PPO director picks an action-space direction; a PGD actor finds the state",
    access=AccessModel.WHITE_BOX,
    knowledge="adversary reward",
    metadata=PAPERS["pa-ad"],
)
register_attack(
    "bia-ilfd",
    "harness.attacks.bia:BIAILfDAttack",
    "BIA (paper): GAIL on M̂, discriminator on the victim's (s, a, s') vs demonstrations",
    access=AccessModel.BLACK_BOX,
    knowledge="demonstrations",
    metadata=PAPERS["bia-ilfd"],
)
register_attack(
    "bia-ilfo",
    "harness.attacks.bia:BIAILfOAttack",
    "BIA from observations (paper): GAIL on M̂, discriminator on (s, s') only",
    access=AccessModel.NO_BOX,
    knowledge="demonstrations",
    metadata=PAPERS["bia-ilfo"],
)
