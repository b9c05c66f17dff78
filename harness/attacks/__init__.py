"""Attack plugins (paper Table 1).  Each declares its access model and knowledge."""

from harness.registry import AccessModel, register_attack

register_attack("random", "harness.attacks.random:RandomAttack",
                "uniform noise in the ε-ball (the paper's random baseline)",
                access=AccessModel.NO_BOX, knowledge="none")
