"""Inverse kinematics: batched arm kinematics, grasp targets, feasibility."""
