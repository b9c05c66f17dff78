"""What every SB3-based plugin shares: hyperparameters as SB3 constructor arguments, vec
envs, observation normalisation, and loading victims.  Victims (defenses), target policies
and adversaries (attacks) are all built here, so the recipe has one definition."""
