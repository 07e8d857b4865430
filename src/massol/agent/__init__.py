"""The agent: one estimator's step (batched pure functions), the online :class:`Agent`, guidance."""

from massol.agent.agent import Agent, Estimate

__all__ = ["Agent", "Estimate"]
