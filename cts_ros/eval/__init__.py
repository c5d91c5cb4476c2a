"""Evaluation against alternatives: the pink baseline, the feasibility oracle (issue 11)."""
