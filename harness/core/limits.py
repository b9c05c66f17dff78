"""Size limits of what the project commits."""

ZOO_LIMIT_BYTES = 100 * 2**20
"""The zoo folder's size limit (SPEC: the committed artifacts stay under 100 MB)."""
