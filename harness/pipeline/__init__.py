"""Run = graph of jobs over a content-addressed artifact store (SPEC §5, §8)."""
