"""Reference trajectories zeta for the MP-shaped reward: hierarchical planning with OMPL
(base in SE(2), then torso + arm), collision-checked in the Drake scene twin and verified at
fine resolution. The planner never acts; its paths only shape reward."""
