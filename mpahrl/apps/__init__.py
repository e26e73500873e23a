"""Jobs built on the library: demo, training, evaluation. May import sims."""
