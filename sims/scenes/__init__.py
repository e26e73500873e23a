"""Embedded procedural apartments (layout data, SAPIEN builder) and the ReplicaCAD path."""
