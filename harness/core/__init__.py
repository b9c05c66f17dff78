"""The bottom layer: typed errors, plugin specs and the registry, protocol v1 (with its
metrics and the one best-attack rule), the threat model, and small utilities (atomic
files and content keys, seeding, provenance, progress bars).  It imports nothing else
from the harness."""
