"""Teleport-free execution of whole tasks: the episode runner, evaluation and its metrics."""
