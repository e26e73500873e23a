"""ManiSkill3 scenes and environments for mpahrl (they use the mpahrl library, never the reverse)."""
