"""Scene mirror: SAPIEN scenes and their Drake twins."""
