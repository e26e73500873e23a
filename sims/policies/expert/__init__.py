"""The scripted expert, split by behaviour: ``tracking`` (zeta's base and arm), ``grasp``
(objects), ``handle`` (drawers and doors), ``phases`` (the phase enum and state), ``expert``
(the policy that sequences them)."""

from sims.policies.expert.expert import ScriptedExpert, run_expert
from sims.policies.expert.phases import Phase

__all__ = ["Phase", "ScriptedExpert", "run_expert"]
