"""The five algorithms are one learner with three switches (paper section 5, "Comparisons")."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Algorithm:
    """One of the five algorithms as three switches: `adapts`, `offset`, `learned_advantage`."""

    name: str
    paper_name: str
    adapts: bool  # takes an inner policy-gradient step (DR does not: alpha = 0)
    offset: bool  # learns theta_offset, added to the adapted parameters only
    learned_advantage: bool  # inner step uses A_psi(s, a, s') instead of rewards
    summary: str

    @property
    def needs_rewards_to_adapt(self) -> bool:
        """Whether its inner step needs rewards (MAML and MAML + offset)."""
        return self.adapts and not self.learned_advantage


ALGORITHMS: dict[str, Algorithm] = {
    a.name: a
    for a in (
        Algorithm("dr", "DR", False, False, False, "domain randomization: one robust policy, no adaptation"),
        Algorithm("maml", "MAML", True, False, False, "MAML-RL (+ Meta-SGD), inner step on reward advantages"),
        Algorithm("maml-offset", "NoRML w/o LAF", True, True, False, "MAML with the learned parameter offset"),
        Algorithm("maml-laf", "NoRML w/o offset", True, False, True, "reward-free inner step, no offset"),
        Algorithm("norml", "NoRML", True, True, True, "learned advantage A_psi(s, a, s') + learned offset"),
    )
}

ALGORITHM_NAMES: tuple[str, ...] = tuple(ALGORITHMS)


def get_algorithm(name: str) -> Algorithm:
    """The algorithm named `name` (`norml`, `maml`, ...); ValueError naming the choices otherwise."""
    try:
        return ALGORITHMS[name]
    except KeyError:
        raise ValueError(f"unknown algorithm {name!r}; choose one of: {', '.join(ALGORITHM_NAMES)}") from None
