"""``hclm_lerobot.choices.Choice``: the named choices read from configs and command lines."""

from __future__ import annotations

import pytest

from hclm_lerobot.errors import ConfigError
from hclm_lerobot.tasks.base import Orientation, Scenery
from hclm_lerobot.wbc.locomotion.base import LocomotionMode


@pytest.mark.parametrize("enum, label", [(Orientation, "orientation"), (Scenery, "scenery"),
                                         (LocomotionMode, "locomotion mode")])
def test_a_choice_reads_its_members_values_in_any_case_and_names_itself_when_unknown(enum, label):
    for member in enum:
        assert enum.parse(member) is member
        assert enum.parse(member.value.upper()) is member
    assert enum.values() == tuple(m.value for m in enum)
    with pytest.raises(ConfigError) as info:
        enum.parse("nope")
    assert str(info.value) == f"unknown {label} 'nope'; choose one of {list(enum.values())}"


def test_the_command_lines_offer_the_enums_values():
    from hclm_lerobot.scripts.eval import build_parser as eval_parser
    from hclm_lerobot.scripts.record import build_parser as record_parser

    for parser in (eval_parser(), record_parser()):
        actions = {a.dest: a for a in parser._actions}
        assert tuple(actions["scenery"].choices) == Scenery.values()
    assert tuple({a.dest: a for a in eval_parser()._actions}["orientation"].choices) == Orientation.values()
