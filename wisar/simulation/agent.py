"""The simulated participant as an agent of the session runner (``wisar run --agent model``,
``wisar simulate``).

:class:`ModelAgent` answers what the runner asks of an agent (``study.interfaces.Agent``: forms,
the key presses of a video, the post-video answers, training repeats) with the model of
:mod:`wisar.simulation.model`; it knows the runner only through those types.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

from study.agent_api import FormAnswer, FormItem, KeyPress, PostVideoAnswers, TrialContext
from wisar.simulation.model import (TrialPlan, answer_item, copied_items, draw_subject, plan_trial, post_video_answers,
                                    scheduled_pitches, target_table, tone_reports)
from wisar.simulation.params import ParticipantParams, load_params
from wisar.simulation.streams import PHASE_CODES, STREAM_POST, STREAM_TONES, STREAM_TRIAL, rng_for


def _trial_keys(trial: TrialContext) -> tuple:
    return (PHASE_CODES.get(trial.phase, 0), trial.training_pass or 0, trial.trial, trial.video_id)


class ModelAgent:
    """The simulated participant as an :class:`study.interfaces.Agent` for the session runner.

    Parameters
    ----------
    params : ParticipantParams, optional
        Default: :func:`load_params` ``()``.
    run : int or None
        The run number (the participant). None counts as 0 (for callers that
        only pass ``seed``); ``wisar simulate`` passes the run number.
    seed : int
        Seed of the participant model; the agent's every decision is a
        function of ``(seed, run)`` and the trial or item it concerns.

    The runner calls :meth:`plan_video` before a video and :meth:`post_video`
    after it; the plan of the trial is kept (and recomputed if the session was
    resumed between the two) so the answers follow from what happened.
    """

    name = "model"

    def __init__(self, params: ParticipantParams | None = None, *, run: int | None = None, seed: int = 0) -> None:
        self.params = load_params() if params is None else params
        self.run = 0 if run is None else int(run)
        self.seed = int(seed)
        self.subject = draw_subject(self.params, seed=self.seed, run=self.run)
        self._plans: dict[tuple, TrialPlan] = {}
        self._follows: dict[str, str] | None = None  # the thesis' until on_protocol

    def on_protocol(self, protocol) -> None:
        """The session's protocol, before its first screen: which follow-up items copy another's answer
        (:func:`wisar.simulation.model.copied_items`; refused by name when its items do not allow it)."""
        self._follows = copied_items(protocol.screens, self.params)

    def answer_form(self, item: FormItem) -> FormAnswer:
        return answer_item(item, seed=self.seed, run=self.run, params=self.params, follows=self._follows)

    def _plan(self, trial: TrialContext) -> TrialPlan:
        key = _trial_keys(trial)
        if key not in self._plans:
            table = target_table(trial.targets, fps=trial.fps)
            rng = rng_for(self.seed, self.run, STREAM_TRIAL, *key)
            self._plans[key] = plan_trial(table, display=trial.display, task=trial.task,
                                          duration_s=trial.frames / trial.fps, subject=self.subject,
                                          params=self.params, rng=rng,
                                          keys=dict(trial.target_keys) if trial.target_keys else None,
                                          factors=trial.factors)
        return self._plans[key]

    def plan_video(self, trial: TrialContext) -> Sequence[KeyPress]:
        return list(self._plan(trial).presses)

    def post_video(self, trial: TrialContext, tones_presented: dict[str, int]) -> PostVideoAnswers:
        plan = self._plan(trial)
        key = _trial_keys(trial)
        tones = tone_reports(tones_presented, display=trial.display, task=trial.task, subject=self.subject,
                             params=self.params, rng=rng_for(self.seed, self.run, STREAM_TONES, *key),
                             pitches=trial.pitches if trial.pitches is not None else scheduled_pitches(trial.tones),
                             factors=trial.factors)
        position = trial.trial if trial.phase == "study" else 1
        return post_video_answers(plan, tones, display=trial.display, task=trial.task, position=position,
                                  subject=self.subject, params=self.params,
                                  rng=rng_for(self.seed, self.run, STREAM_POST, *key), questions=trial.questions)

    def repeat_training(self, passes_done: int) -> bool:
        return passes_done < self.subject.training_passes


def make_model_agent(*, run: int, seed: int = 0, params_path: str | Path | None = None) -> ModelAgent:
    """A :class:`ModelAgent` with the parameters of ``params_path`` (default: the shipped defaults)."""
    return ModelAgent(load_params(params_path), run=run, seed=seed)
