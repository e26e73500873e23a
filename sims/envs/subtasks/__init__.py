"""Per-subtask rules (success, fail, observation extras, reward state, limits), one class each;
used by the subtask envs and by the sequential env over a whole task."""

from sims.envs.subtasks.articulated import CloseConfig, CloseRules, OpenConfig, OpenRules
from sims.envs.subtasks.base import RulesConfig, SubtaskRules
from sims.envs.subtasks.navigate import NavigateConfig, NavigateRules
from sims.envs.subtasks.pick import PickConfig, PickRules
from sims.envs.subtasks.place import PlaceConfig, PlaceRules

RULES: dict[str, type[SubtaskRules]] = {
    r.type: r for r in (PickRules, PlaceRules, OpenRules, CloseRules, NavigateRules)
}
"""Rules class by subtask type."""

__all__ = [
    "RULES",
    "RulesConfig",
    "SubtaskRules",
    "PickConfig",
    "PlaceConfig",
    "OpenConfig",
    "CloseConfig",
    "NavigateConfig",
    "PickRules",
    "PlaceRules",
    "OpenRules",
    "CloseRules",
    "NavigateRules",
]
