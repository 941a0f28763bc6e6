"""A tuner the plugin and resolver tests register (the fixture that empties the registries,
``clean_registries``, is in conftest.py)."""

from __future__ import annotations


class StayInCell:
    action_mode = "cell"

    def reset(self, env):
        self.agents = list(env.possible_agents)

    def act(self, observations, infos):
        return dict.fromkeys(observations, 5)  # cell (1, 1) of the 4x4 grid
