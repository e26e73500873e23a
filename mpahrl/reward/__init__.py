"""Rewards, written once and vectorized in torch over parallel envs: the MP-guided tracking
reward R_MP and the per-subtask terms R_base + R_col + R_cond of the paper's Appendix A."""
