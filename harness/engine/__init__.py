"""The engine: the M̂ reduction (paper Theorem 1), the vectorised evaluator, and rolling out
demonstrations.  Plugins (attacks, defenses) build on it; it imports no plugin."""
