"""Helpers for the flight and sensor tests: scenarios edited from the shipped ones."""

import copy

from sim.scenario import DEFAULT_SCENARIO_PATH, load_scenario, scenario_from_dict

F450_SQUARE = DEFAULT_SCENARIO_PATH.with_name("f450_square.yaml")


def edited_scenario(base=None, **changes):
    """A validated scenario: ``base`` (path or None = default) with ``a__b__c=value`` edits."""
    data = copy.deepcopy(load_scenario(base).as_dict())
    for dotted, value in changes.items():
        node = data
        *parents, leaf = dotted.split("__")
        for key in parents:
            node = node[key]
        node[leaf] = value
    return scenario_from_dict(data)
