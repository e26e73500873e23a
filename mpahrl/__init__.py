"""mpahrl: motion-planning-augmented hierarchical RL for long-horizon mobile manipulation.

Layering (imports only flow downwards):

    drake_models/        generated Drake-loadable Fetch (tools/build_drake_fetch.py)
    mpahrl.robot         the Fetch: joint spec, Drake model, SAPIEN model
    mpahrl.consistency   proofs that Drake and SAPIEN agree
    sims                 ManiSkill3 scenes and environments (use mpahrl, never the reverse)
    mpahrl.apps, cli     jobs (demo, training, evaluation) and the `mpahrl` command

The core library (everything in mpahrl except ``apps`` and ``cli``) never imports ``sims``.
"""

__version__ = "0.1.0"
