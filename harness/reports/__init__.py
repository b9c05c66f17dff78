"""Reports generated from stored records: terminal summary (tables and leaderboard later)."""
