"""Region goals G_r: feasible base-pose regions built from IK feasibility."""
