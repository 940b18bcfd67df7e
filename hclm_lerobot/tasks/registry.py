"""Scenarios registered by name."""

from __future__ import annotations

from collections.abc import Callable

from hclm_lerobot.errors import ConfigError
from hclm_lerobot.tasks.scenario import Scenario


def _handover_kitchen() -> Scenario:
    from hclm_lerobot.tasks.handover import DynamicHandover

    return DynamicHandover("kitchen")


def _handover_warehouse() -> Scenario:
    from hclm_lerobot.tasks.handover import DynamicHandover

    return DynamicHandover("warehouse")


def _carrying() -> Scenario:
    from hclm_lerobot.tasks.carrying import CooperativeCarrying

    return CooperativeCarrying()


def _packing() -> Scenario:
    from hclm_lerobot.tasks.packing import CooperativePacking

    return CooperativePacking()


SCENARIOS: dict[str, Callable[[], Scenario]] = {
    "handover_kitchen": _handover_kitchen,
    "handover_warehouse": _handover_warehouse,
    "carrying": _carrying,
    "packing": _packing,
}


def make_scenario(name: str) -> Scenario:
    if name not in SCENARIOS:
        raise ConfigError(f"unknown task {name!r}; choose one of {sorted(SCENARIOS)}")
    return SCENARIOS[name]()
