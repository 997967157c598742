"""The simulated participant and what is built on it, above the lab and the analysis.

- :mod:`~wisar.simulation.params`: the parameters (``participant_params.toml``, its validator,
  :func:`~wisar.simulation.params.load_params`).
- :mod:`~wisar.simulation.streams`: the random streams (:func:`~wisar.simulation.streams.rng_for`).
- :mod:`~wisar.simulation.model`: the generative model (pure functions).
- :mod:`~wisar.simulation.agent`: :class:`~wisar.simulation.agent.ModelAgent`, the model as an
  agent of the session runner (``study.agent_api``).
- :mod:`~wisar.simulation.profiles`: study videos without files and their schedules.
- :mod:`~wisar.simulation.fast`: trials and whole studies drawn without the runner.
- :mod:`~wisar.simulation.power`: power curves (``wisar power``).
- :mod:`~wisar.simulation.driver`: simulated sessions through the runner (``wisar simulate``) and
  the reference power estimate.
- :mod:`~wisar.simulation.cli`: the ``simulate`` and ``power`` commands (argument parsing only).

It may import ``study``, ``analysis``, ``stimuli`` and ``wisar_common``; none of them imports it.
This file imports nothing, so ``wisar --help`` (which imports the cli module) stays light.
"""
