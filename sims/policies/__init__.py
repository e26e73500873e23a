"""Policies that act in the subtask envs, behind one interface, and the one episode runner used
by the benchmarks, the tests and (later) the evaluator."""

from sims.policies.base import EpisodeResult, Policy, RandomPolicy, ZeroPolicy, run_episode

__all__ = ["EpisodeResult", "Policy", "RandomPolicy", "ZeroPolicy", "run_episode"]
