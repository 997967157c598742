"""Agents that the layers above the lab add to ``wisar run --agent NAME``.

The lab knows its own agents (``human``, ``oracle``: :func:`study.agents.make_agent`). A program
that plays the participant and lives above the lab -- the simulated participant of
``wisar.simulation``, ``--agent model`` -- registers a factory here when the ``wisar`` command line
is built (``wisar.simulation.cli.register``), so the lab never imports the layer above it.
This module imports nothing, so registering costs ``wisar --help`` nothing.
"""

from __future__ import annotations

from typing import Any, Callable

#: name -> factory(*, run, seed) of an agent (a ``study.agent_api.Agent``).
_FACTORIES: dict[str, Callable[..., Any]] = {}


def register_agent(name: str, factory: Callable[..., Any]) -> None:
    """Make ``--agent name`` build its agent with ``factory(run=RUN, seed=SEED)`` (replacing an earlier one)."""
    _FACTORIES[str(name)] = factory


def agent_factory(name: str) -> Callable[..., Any] | None:
    """The factory registered for ``name``, or None."""
    return _FACTORIES.get(str(name))
