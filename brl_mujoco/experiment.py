"""The growing-batch experiment: the one place that wires envs, data, learn, agents, evaluate.

Protocol (BENCHMARKS.md section 3): collect an episode with the exploring policy, append it
to the batch, run fitted-Q iterations on the whole batch, evaluate the greedy policy on the
task's fixed evaluation start states, keep the best policy; repeat.

Determinism: episode k is collected with the environment reset to seed ``[seed, k]`` and a
policy generator from the same pair, and every regressor gets ``random_state = seed``, so a
run is a pure function of its config.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from brl_mujoco.agents import (
    BoltzmannPolicy,
    EpsilonGreedyPolicy,
    GPOptimismPolicy,
    GreedyPolicy,
    StateActionCounts,
    UCB1Policy,
)
from brl_mujoco.data import Batch, collect_episodes
from brl_mujoco.envs.registry import get_spec
from brl_mujoco.evaluate import EvaluationResult, Evaluator
from brl_mujoco.learn.fqi import FittedQIteration
from brl_mujoco.learn.update_rules import make_update_rule
from brl_mujoco.validation import check_integer

__all__ = ["EXPLORATIONS", "LEARNERS", "EpisodeMetrics", "Experiment", "ExperimentConfig", "LearnerConfig",
           "cost_to_go_bounds", "failure_hint_states", "make_exploration", "make_regressor"]  # fmt: skip


@dataclass(frozen=True)
class LearnerConfig:
    """A fitted-Q learner: regressor, update rule, action encoding, exploration.

    Attributes:
        regressor: ``"neural"`` (NFQ), ``"extra_trees"`` (Ernst 2005), ``"gp"`` or ``"local_gp"``.
        regressor_params: keyword arguments of that regressor.
        update_rule: a name in `brl_mujoco.learn.update_rules.UPDATE_RULES`; `update_params` its arguments.
        action_encoding: ``"input"`` (the action's command as an extra input) or ``"per_action"``.
        gamma, iterations_per_episode: discount per control step and fitted-Q iterations after each episode.
        averaged_fits: the Q-function is the mean of this many latest fits (`FittedQIteration`).
        bounded_values: clip the successor values into the task's cost-to-go range
            (`cost_to_go_bounds`) before the update rule (`FittedQIteration`'s ``value_bounds``).
        epsilon, epsilon_decay, min_epsilon: epsilon-greedy exploration, decayed per episode.
        hint_to_goal: number of goal states sampled for NFQ's hint-to-goal (0: off).
        hint_to_failure: number of failure states sampled as hints whose cost to go is the task's
            failure cost (0: off): hint-to-goal's counterpart for the failure set, drawn just past
            the edges the task's ``[working]`` table sets (`failure_hint_states`). Without them an
            early batch that never failed tells the fit nothing of the edge: NFQ extrapolates
            low costs past it, and its greedy policy drives off it.
        random_episodes: episodes collected with uniformly random actions before learning.
        exploration: the exploring policy, a name in `EXPLORATIONS`: ``"epsilon_greedy"`` (the
            epsilon fields above), ``"boltzmann"``, ``"ucb1"`` or ``"gp_optimism"`` (thesis eq. 2.18,
            GP regressors only); `exploration_params` its parameters (see `make_exploration`).
        model: model learning and planning (thesis Alg. 10) around the FQI: empty for model-free,
            else the `brl_mujoco.learn.model_based.ModelBasedFQI.from_config` keys (``type``,
            ``params``, ``planner``, ``synthetic_ratio``, ``horizon``, ``tau``, ``lookahead``, ...).
        action_repeat: the decision period in control steps: every policy of the run (exploring,
            greedy, evaluated) holds its action this long, and the FQI learns on one row per decision
            (`Batch.decisions`) with discount ``gamma ** action_repeat``. The batch keeps every step.
            With a `model`, the model too learns decisions, and the planner plans in decisions.
        acceptance: empty for none, else the greedy policy changes only where a model learned from
            the batch rates the new one no worse (`brl_mujoco.learn.acceptance.AcceptanceGatedFQI`):
            after each update both greedy policies are rolled out in a transition model fitted on
            the real transitions, from 2 x ``n_starts`` validation starts, and scored by the task's
            evaluation costs. Keys: ``model`` (``"gp"`` or ``"ensemble"``, default ``"gp"``),
            ``params`` (the model's keyword arguments), ``n_starts`` (default 500), ``starts``:
            ``"visited"`` (the default: half in the task's start box, half at the batch's visited
            states) or ``"evaluation"`` (uniform in the box the task's evaluation start states span:
            fresh draws from the distribution the policy is tested on, never those states
            themselves), ``quorum`` (with ``"ensemble"``: the fraction of members that must rate
            the new policy no worse, besides their mean; default None). The exploring policy acts on
            the learner's own, latest Q. With a `model`, the gate sits inside it: it scores the
            fitted Q-functions' own greedy policies (not plans), the greedy plans take the accepted
            Q as terminal value and guide, and the exploring plans and synthetic planning the
            learner's own. Not with an `action_repeat` above 1.
        start_curriculum: a reverse curriculum (Florensa et al. 2017) over the first N training
            episodes, for goals that random exploration never reaches: episode k < N starts at
            ``c + (k + 1) / N * (x - c)``, x uniform in the task's start box and c the middle of the
            goal box within the working set; later episodes start as the task says. Evaluation
            always uses the task's fixed start states. 0: off.
    """

    regressor: str = "neural"
    regressor_params: dict[str, Any] = field(default_factory=dict)
    update_rule: str = "q_batch"
    update_params: dict[str, Any] = field(default_factory=dict)
    action_encoding: str = "input"
    gamma: float = 0.95
    iterations_per_episode: int = 5
    averaged_fits: int = 1
    bounded_values: bool = False
    epsilon: float = 0.3
    epsilon_decay: float = 1.0
    min_epsilon: float = 0.0
    hint_to_goal: int = 0
    hint_to_failure: int = 0
    random_episodes: int = 1
    exploration: str = "epsilon_greedy"
    exploration_params: dict[str, Any] = field(default_factory=dict)
    model: dict[str, Any] = field(default_factory=dict)
    action_repeat: int = 1
    acceptance: dict[str, Any] = field(default_factory=dict)
    start_curriculum: int = 0


_NFQ = {"hidden_layer_sizes": (20, 20), "n_epochs": 200, "n_threads": 1}
_NFQ_LARGE = {**_NFQ, "hidden_layer_sizes": (40, 40), "n_epochs": 1000}


def _gp(regressor: str, length_scale: list[float], **params: Any) -> LearnerConfig:
    kernel = f"C(1.0) * Matern(length_scale={length_scale}, nu=2.5) + WhiteKernel(1e-3)"
    params = {"kernel": kernel, "hyperparameters": "fixed", "normalize_y": True, **params}
    return LearnerConfig(regressor, params, "q_learning", action_encoding="per_action", iterations_per_episode=10,
                         epsilon=0.5)  # fmt: skip


# NFQ explores with epsilon 0.1: measured here against 0.3 (CLS2's demos use 0.5), it reached X+
# from all 1000 mountain-car starts after 3-5 episodes instead of 9, at a lower best test cost.
LEARNERS: dict[str, LearnerConfig] = {
    "nfq": LearnerConfig("neural", _NFQ, "q_learning", hint_to_goal=100, epsilon=0.1),
    "nfq-qbatch": LearnerConfig("neural", _NFQ, "q_batch", hint_to_goal=100, epsilon=0.1),
    # The same, its Q-function the mean of the last 5 fits (FittedQIteration's averaged_fits): on the
    # mountain car (seeds 0 and 1, 20 episodes) no late collapse (test cost <= 34 from episode 13 on,
    # against 300-400 without), but slower to solve (benchmarks/learners.py, 5 seeds: median 10
    # episodes against 6).
    "nfq-qbatch-averaged": LearnerConfig("neural", _NFQ, "q_batch", hint_to_goal=100, epsilon=0.1, averaged_fits=5),
    # The same with tighter fits: 40-40 units and 1000 Rprop epochs, the successor values clipped to
    # the cost-to-go range (bounded_values). Why: nfq-qbatch's fits stop while their loss still falls
    # (on its own mountain-car targets, seed 0: a scaled MSE of up to 2.6e-3 after 200 epochs, 2e-5
    # with 40-40/1000), and its two worst collapses there came with its two loosest fits; the tighter
    # net let Q-Batch's targets fall below 0 (to -0.10 by episode 7, seed 3), hence the clipping.
    # Measured against nfq-qbatch in one run (benchmarks/learners.py, mountain car, 5 seeds, 20
    # episodes): shallower collapses (the worst success after first solving, median 57% against 8%;
    # the final success, median 98% against 74%), but no sooner solved (median 7 episodes against 6),
    # a higher best test cost (median 29.19 against 27.72), and 1.9x the wall time.
    "nfq-qbatch-large": LearnerConfig("neural", _NFQ_LARGE, "q_batch", hint_to_goal=100, epsilon=0.1,
                                      bounded_values=True),
    # nfq-qbatch-large with its Q-function the mean of its last 3 fits: the tighter fits let averaging
    # steady the policy without nfq-qbatch-averaged's slow start (5 fits of the 20-20 net: median 10
    # episodes). Measured in one benchmarks/learners.py run (mountain car, 5 seeds, 20 episodes; the
    # figures above from the run before it, same machine): solved at episode 7 on every seed but one
    # (15), best test cost median 27.31 (26.54 on seed 0; the limit is 26.97), the largest later rise
    # over the best median 14% (0% on seed 4, 114% on seed 3; nfq-qbatch-large 1017%, nfq-qbatch 937%),
    # final success 100% on every seed. It fits as many networks as nfq-qbatch-large (seed 4: 379 s).
    # Why 5 fitted-Q iterations per episode: at 10 (a later run, same benchmark and settings) it solved
    # sooner (at episodes 2, 14, 3, 9, 4, and on seeds 5-9 at 8, 4, 3, 6, 2: median 4 over the 10),
    # but less steadily (the worst success after first solving, median 76% against 98%; the largest
    # later rise, median 350% against 14%); at 10 averaging 5 fits, slower (seeds 0-3: episodes 6, 10,
    # 12, 9); at 10 after each of the first 4 episodes, then 5, at episodes 2, 8, 3, 9, 4 (median 4),
    # neither steady (worst success after solving, median 83%; largest later rise, median 67%) nor as
    # good (best test cost median 28.00).
    # The weight init alone moves one update's test cost by more than the 1% later-rise target: from
    # the batch and Q of seeds 0 and 4 after 14 episodes, episode 15's update gave costs of
    # 26.54-31.58 and 27.54-29.49 over 5 init seeds (the run's own and 4 others); each fit the mean
    # of 3 inits did not narrow it (26.88-29.05 and 27.72-31.13 over 5 draws). Nor did any of these
    # speed solving at 10 iterations (seeds 0-2, at most 5 episodes; without: 2, 14, 3): every
    # iteration the mean of 3 inits, solved at 4, never, 4; temporally extended epsilon-greedy
    # exploration (Dabney et al. 2021: epsilon 0.1, the random action held for a Zipf(2) number of
    # steps), at 2, never, never; each fit warm-started from the last one's weights, at 1, never,
    # never (seed 3 too: never).
    # On the stochastic twin (same benchmark): seeds 0-4 solved at episodes 5, 12, never (best 99.3%),
    # 10, 9; best test cost median 27.47; largest later rise median 9%.
    "nfq-qbatch-large-averaged": LearnerConfig("neural", _NFQ_LARGE, "q_batch", hint_to_goal=100, epsilon=0.1,
                                               bounded_values=True, averaged_fits=3),
    "nfq-watkins": LearnerConfig("neural", _NFQ, "watkins_q_lambda", {"lam": 0.8}, hint_to_goal=100, epsilon=0.1),
    "trees": LearnerConfig(
        "extra_trees", {"n_estimators": 50, "min_samples_leaf": 2}, "q_learning", action_encoding="per_action"
    ),
    # GP-FQI as CLS2's GP controller (one GP per action, Matern-5/2 + noise, fixed hyperparameters,
    # 10 fitted-Q cycles after every episode, epsilon 0.5), with hyperparameters tuned here: CLS2's
    # (length scale e^0.7 on raw inputs, noise std e^0.05) smooth the mountain car's value away.
    # Targets are standardised (normalize_y), so signal 1 and noise std ~0.03 are relative to their
    # std; length scales are per input in its own units, one set per task ("gp": the mountain car,
    # position and velocity; "gp-pendulum": angle and angular velocity).
    "gp": _gp("gp", [0.3, 1.0]),
    "gp-pendulum": _gp("gp", [0.5, 1.5]),
    # Local GPs (thesis Alg. 8): the same kernels, regions of at most 300 transitions per action.
    "local-gp": _gp("local_gp", [0.3, 1.0], max_region_size=300),
    "local-gp-pendulum": _gp("local_gp", [0.5, 1.5], max_region_size=300),
    # The marginal-likelihood variant: the kernel above as the optimiser's starting point.
    "gp-ml": _gp("gp", [0.3, 1.0], hyperparameters="marginal_likelihood"),
}
# nfq-qbatch-large-averaged behind the acceptance gate (LearnerConfig.acceptance): its greedy policy
# changes only where a GP model of the batch's transitions rates the new one no worse. The gate leaves
# the batch and the learner's own Q as they were, so its policies are the ungated run's, some kept longer.
# Measured in one benchmarks/learners.py run (mountain car, 5 seeds, 20 episodes, 2 jobs; the ungated
# figures in nfq-qbatch-large-averaged's comment): the largest later rise over the best 0.8, 0, 0, 0,
# 0% (ungated: median 14%, worst 114%); best test cost 26.54, 31.94, 28.42, 27.31, 27.31 (median
# 27.31, as ungated); solved at episodes 7, never, 7, 7, 9 (ungated 7, 15, 7, 7, 7); final success
# 100% on every seed but seed 1. The price is that stall: on seed 1 it kept, from episode 5, a policy
# reaching X+ from 99.6% of the starts (test cost 31.94) and rejected all 15 updates after it. By the
# test cost itself it was right to, but for two: the learner's own policies cost 84-392 at episodes
# 6-14 and 32.79-41.64 (X+ from every start) at 15-20, but for 31.10 and 31.27 at episodes 18 and 19,
# which the model rated 2% and 5% worse than the kept one (the held policy's 4 failures cost it 4.0
# of its mean; a policy that solves is not always the cheaper). It accepted 13, 3, 9, 6, 12 of the 20
# updates, few after episode 13. 677-1078 s a run (ungated seed 4: 379 s). At 10 iterations per episode
# (seeds 0, 1 of a stopped run) it solved at episodes 2 and 14, best 26.70 and 28.61: the ungated
# 10-iteration run's pace, which the gate cannot beat.
LEARNERS["nfq-qbatch-gated"] = dataclasses.replace(LEARNERS["nfq-qbatch-large-averaged"],
                                                   acceptance={"model": "gp", "params": {}, "n_starts": 500})  # fmt: skip
# nfq-qbatch-large-averaged at 10 iterations whose policies, exploring and greedy, plan at decision
# time: a cross-entropy search over the next 10 decisions (0.5 s; 16 candidates x 2 rounds) in an
# ensemble model of the batch's transitions, the fitted Q as terminal value (ModelBasedFQI's
# lookahead), each candidate scored by its mean over the 5 members' own rollouts (particles: PETS's
# trajectory sampling). No synthetic transitions: the FQI is NFQ + Q-Batch on the real batch alone;
# the plans correct its greedy policy where the next half second shows a better way (the left
# edge's failure, the goal). Scratch runs around Experiment (mountain car, seeds 0-9, at most 3
# episodes, stopped once solved, X+ from all 1000 CLS2 starts): solved at episodes 1, 1, 1, 1,
# 2, never, 2, 1, 1, 1: median 1 (the same FQI without plans, at 10 iterations: 2, 14, 3, 9, 4, 8,
# 4, 3, 6, 2); seed 5 reached 99.4% at its first episode, then 61.3% and 75.7%. Why particles:
# scored in the members' mean (a session before, at most 4 episodes) it solved at 1, 1, never, 2,
# never, never, 2, never, never, never (seed 7's lost starts all off the left edge): to climb to
# X+ the car must swing up the left hill and turn before its edge, and where the members disagree
# about that turn their mean is a safe-looking middle way. With the true equations as the model,
# seed 7's fitted Q after the random episode and the same search reached X+ from all 1000 starts
# (in the mean model 97.1%, 29 off the edge; with particles 100%), so the model, not the search or
# the Q, lost them; a GP model, its one-step error there lower, lost 53. The plans cost test cost
# (solved: 34.98-63.58, against 26.97 at the limit) and time: an episode, its update and the
# evaluation of the 1000 starts took a median 429 s on one core (296-1410 s over the 14 measured,
# the longest seed 5's 61%; some shared the 2 cores with a third process; in the mean model a
# median 204 s), seed 7's first evaluation by itself 359 s (in the mean model 146 s). In the mean
# model, optimistic exploring plans (optimism 0.01, as model-based-cartpole's) and 20-decision plans
# did not solve seeds 2, 4, 7 within 3-4 episodes. Why both policies plan (lookahead policies;
# scratch runs, 8 episodes, every one evaluated): with plans for exploring only, the fitted Q's own
# policy solved at 7, never, never, 7, 5, never, 6, 4, never, 5 (seeds 0-9): later than without
# plans on 8 seeds (sooner on seed 3), as the plans reach the goal in tens of steps and the batch
# grows slowly (496-1179 transitions after 8 episodes); with plans for the greedy policy only (the
# batch as without plans), seed 1's plans kept X+ from >= 99.9% of the starts at every episode
# (test cost 33.03-41.16) while its fitted Q fell to 64%, but seed 0's reached fewer starts than its
# fitted Q at 6 of episodes 2-8 (91.4-99.7% against 99.8-100%; the fitted Q's test cost reached
# 27.84, the plans' 35.86 at best). Guided plans (lookahead guided; README, seeds 0-9, 3 episodes):
# solved at 1, 1, 1, 3, 2, never, 2, 1, 1, 1, cheaper at 7 of 8 same-episode solves (lowest 27.43),
# but they held X+ worse (seeds 7, 8: 95.7, 87.8% at episode 3; unguided 100%), so they stay off;
# guiding the greedy plans alone, on the unguided batch, seed 7's episode 3 reached 84.6% (its lost
# starts park where the fitted value is optimistic; a 60-step guide, guide_horizon, solved there).
# The acceptance gate inside the model and the long guide are measured in the README.
LEARNERS["nfq-qbatch-lookahead"] = dataclasses.replace(
    LEARNERS["nfq-qbatch-large-averaged"], iterations_per_episode=10,
    model={"type": "ensemble", "synthetic_ratio": 0,
           "lookahead": {"horizon": 10, "n_candidates": 16, "n_elites": 4, "n_iterations": 2, "particles": True}},
)  # fmt: skip
# nfq-qbatch-large-averaged at 10 iterations, trained on the real batch plus episodes imagined in an
# ensemble model (ModelBasedFQI's imagination, Dyna-style): after each episode FQI runs on the real
# batch; then 100 episodes of at most 150 steps, half from the start box and half uniformly in the
# box the real states span, are rolled out in the model, each in one member, by that Q's decision-
# time plans (nfq-qbatch-lookahead's search) acting greedily, with the other action's one-step branch
# from every imagined state; then FQI runs on real + imagined, afresh from the cost to go's upper
# bound. The fitted Q's own greedy policy is evaluated and saved: no model at run time. Scratch runs
# (mountain car, 1000 CLS2 starts, every episode evaluated; README): X+ from all 1000 starts after
# episodes 2, never within 3 (99.6% at 3), 1, 1, 1, 1 on seeds 0-5 (the same FQI without the model,
# at 10 iterations: 2, 14, 3, 9, 4, 8); best test cost 28.43-32.83 where solved (the limit: 26.97).
# Why each part: continued from the first fit, the second kept that fit's optimism (Q-Batch's target
# is the lower of the bootstrap and the observed return): on seed 2 after one episode the fitted Q's
# greedy policy agreed with the imagined plans at 57% of their states and reached X+ from 16.3% of
# the starts, while the plans reached the goal from all 100 imagined starts; restarted, 100%. Without
# the branches a path shows FQI one action per state (seed 1, episode 1, imagined from the start box
# alone, no restart: 88% without them, 95.8% with). Starts at visited states instead of in their box:
# at episode 3, X+ from 100, 91.1, 70.1% of the starts on seeds 0-2 (in the box: 100, 99.6, 99.8%);
# the CLS2 starts span x in [-1, 0] and v in [-1, 1], the start box [-0.75, -0.25] x [-0.5, 0.5].
# The price is time: 130-423 s an episode (2-3 processes on 2 cores), with up to 22 416 imagined
# transitions in each fit.
LEARNERS["nfq-qbatch-imagined"] = dataclasses.replace(
    LEARNERS["nfq-qbatch-large-averaged"], iterations_per_episode=10,
    model={"type": "ensemble", "synthetic_ratio": 0,
           "imagination": {"n_episodes": 100, "horizon": 150, "branch": True, "starts": "visited_box",
                           "search": {"horizon": 10, "n_candidates": 16, "n_elites": 4, "n_iterations": 2,
                                      "particles": True}}},
)  # fmt: skip
# nfq-qbatch-imagined behind the acceptance gate, scored in an ensemble fitted as the imagination's
# (the same seed and real batch), each policy rolled out in every member alone (the members' mean
# and the GP both rated seed 4's episode-2 policy better; in the simulator it cost 29% more).
# Scratch runs (mountain car, 1000 CLS2 starts, seeds 0-5, 6 episodes; README): X+ from all starts
# after episodes 2, 4, 1, 1, 1, 1; best test cost 27.78-29.68; after the best, at most 1.2% above it
# (ungated, 10 episodes, seeds 0 and 1: 3.5% and 212%).
LEARNERS["nfq-qbatch-imagined-gated"] = dataclasses.replace(
    LEARNERS["nfq-qbatch-imagined"], acceptance={"model": "ensemble", "params": {}, "n_starts": 500})
# nfq-qbatch-imagined-gated imagining at its first 4 updates only (imagination max_real_episodes),
# then NFQ + Q-Batch on the real batch alone (10 iterations an episode): the imagined fits solve at
# once, and the gate holds them while the model-free fits, which collapse once the imagined
# transitions leave the batch, learn again from the real one. Its gate scores from starts drawn in
# the box the evaluation starts span and accepts only where a majority of the 5 members agree: with
# the visited-state starts its scores ranked policies 1-3% apart wrongly, and with the mean alone one
# member's score carried it. benchmarks/learners.py (mountain car, 1000 CLS2 starts, seeds 0-9, 30
# episodes, pooled with --merge; README): X+ from all starts after episodes 2, 4, 1, 1, 1, 1, 6, 1,
# 1, 1 (median 1); best test cost 27.59, 26.76, 27.69, 27.17 (X+ from 99.8%), 27.05, 26.50, 26.89,
# 27.42, 28.45, 27.20 (median 27.19); after the best, none above it (the gate replayed on seeds
# 0-4's saved fits with the visited-state starts: median 27.61, seed 2 later 1.34% above its best).
_IMAGINED_GATED = LEARNERS["nfq-qbatch-imagined-gated"]
LEARNERS["nfq-qbatch-imagined-then-real"] = dataclasses.replace(
    _IMAGINED_GATED, model={**_IMAGINED_GATED.model,
                            "imagination": {**_IMAGINED_GATED.model["imagination"], "max_real_episodes": 4}},
    acceptance={**_IMAGINED_GATED.acceptance, "starts": "evaluation", "quorum": 0.6})
# Model learning and planning (thesis Alg. 10): Extra-Trees FQI on real transitions plus synthetic
# ones planned in a per-output GP model (benchmarks/model_based.py compares with model={}).
_PLAN = {"type": "gp", "planner": "shooting", "synthetic_ratio": 3, "horizon": 40, "tau": 0.5,
         "planner_params": {"n_candidates": 16}}  # fmt: skip
# The cart-pole tasks' 20 ms cycle (CLS2; the mountain car's is 50 ms): gamma 0.98, the same
# discount per second as 0.95 per 50 ms. At 0.95 per 20 ms the horizon is 0.4 s, shorter than a
# fall takes to develop: NFQ + q_batch (seeds 0 and 1, 65-75 episodes, evaluated every 5) never
# kept the pole up from more than 16% of the CartPoleBalance starts. At 0.98, in 60 episodes
# (benchmarks/learners.py, seeds 0-4), the best evaluation of every NFQ variant balanced from
# 74-100% of them (nfq-qbatch: 94-100%); Extra-Trees from 4-21% only. At 0.99, 0.01 per step
# forever costs as much as failing (1.0). No hint-to-goal: X+ is not terminal and bounds only angle
# and position, so hint states get any velocity in the observation box (states about to fail,
# labelled cost-to-go 0). Measured at 0.98 with hints: seed 0 still failed from >= 58% of the starts
# up to episode 50 (0% without); seed 1 balanced from 96% by episode 40 (without: 100% by 50).
# Decisions every 3 cycles (action_repeat=3, 60 ms): a 20 ms push barely changes the state, so the
# fitted Q hardly tells the two actions apart. NFQ + q_batch, seeds 0-4, 60 episodes, evaluated
# every 5: best success (in X+ at the end) 76, 85, 7, 33, 9% and best test cost 251, 189, 470, 428,
# 493, against 4, 11, 0, 2, 0% and 493-604 deciding every cycle; every 2 cycles: 3, 96, 6, 85, 1%;
# every 5 (seeds 0, 1): <= 4%, too coarse to stay in the goal box. benchmarks/learners.py, 5 seeds: median
# best success nfq 39%, nfq-qbatch 83%, -averaged 54%, -watkins 13%, trees 1% (every cycle: 11, 4, 6, 12, 1%);
# nfq-qbatch-large-averaged (a later run, the same 60 episodes evaluated after each) 92, 85, 5, 91, 1%:
# median 85% (nfq-qbatch: 83%), yet 2 of the 5 seeds never balanced from more than 5% of the starts.
LEARNERS.update({f"{name}-cartpole": dataclasses.replace(LEARNERS[name], gamma=0.98, hint_to_goal=0, action_repeat=3)
                 for name in ("nfq", "nfq-qbatch", "nfq-qbatch-averaged", "nfq-qbatch-large-averaged", "nfq-watkins",
                              "trees")})
LEARNERS["model-based"] = dataclasses.replace(LEARNERS["trees"], model=_PLAN)
LEARNERS["model-based-pendulum"] = dataclasses.replace(LEARNERS["trees"], model={**_PLAN, "horizon": 20})
# The swing-up: trees-cartpole in a torch-ensemble model whose policies, exploring and greedy, plan at
# decision time (ModelBasedFQI's lookahead: CEM over 15 decisions, 0.9 s, the fitted Q as terminal
# value). Greedy on the fitted Q alone, FQI did not swing up even from 1612 s of true-simulator data
# (benchmarks/model_based.py --ceiling: <= 10% of the starts): X+ is a box of zero cost where the
# fitted Q hardly tells the actions apart, and a plan sees where each action leads. Scratch probes:
# with the Sutton-Barto equations as the model and Extra-Trees' Q from 300 true-simulator episodes,
# the plans swung up from 86% of the starts (greedy on that Q: 4%). Without optimism (below), this
# config (benchmarks/model_based.py, seeds 0-4, 15 episodes each) reached a best success from the 100
# starts of 79-95% (median 91%; seed 3 reached 95% at episode 12, 47.9 s of interaction), none solved
# all 100; the same FQI greedy without the model: at most 8%. The plans do not stop on model
# uncertainty: with the synthetic rollouts' tau 0.5 they stopped within a step or two and, valued
# there by the fitted Q, drove the cart off the rail (every evaluation start failed).
# The exploring plans are optimistic where the ensemble disagrees (optimism 0.01, one step's cost):
# on held-out episodes its error was 4x that on its training data, whatever its size, so new data
# was the limit. Trained 10 episodes, then evaluated on the 100 starts, seeds 0-4 reached 88, 81, 86,
# 90, 86% success; without optimism 4, 10, 79, 84, 0%; after 15 episodes 90, 89, 95, 73, 91%
# (benchmarks/model_based.py --eval-every 5; none all 100). The starts still lost had swung up, then
# let the cart drift out of X+ or the pole fall; the greedy plans search wider (lookahead greedy:
# 80 x 3, 8 elites), which leaves the exploring plans and so the batch as they were and triples the
# cost of an evaluation. With it (benchmarks/model_based.py --seeds 5 --episodes 15 --eval-every 5),
# success at episodes 5/10/15: seed 0 0/95/97%, 1 82/91/99%, 2 93/99/100% (all 100 starts at 82.1 s of
# interaction), 3 0/99/73%, 4 44/93/99%: 95% after a median 10 episodes, 53.9 s (model-free: 0%).
# A still wider greedy search (160 x 3, 16 elites; twice the evaluation time), benchmarks/model_based.py
# --seeds 5 --episodes 10 --eval-every 10: after 10 episodes seeds 0-4 reached 90, 90, 100, 100, 94%,
# so it solved all 100 starts within PILCO's 64 s for seeds 2 and 3 (53.9, 37.6 s of interaction), but
# reached 95% on fewer seeds than 80 x 3 at episode 10 (95, 91, 99, 99, 93%). Neither solves the median
# seed within 64 s; 80 x 3 stays, at half the evaluation time.
LEARNERS["model-based-cartpole"] = dataclasses.replace(
    LEARNERS["trees-cartpole"],
    model={**_PLAN, "type": "ensemble", "horizon": 30,
           "lookahead": {"horizon": 15, "n_candidates": 40, "n_elites": 5, "n_iterations": 2, "optimism": 0.01,
                         "greedy": {"n_candidates": 80, "n_elites": 8, "n_iterations": 3}}},
)  # fmt: skip
# NFQ + Q-Batch on the soccer-robot tasks (benchmarks/robot.py). Rotate: gamma 0.98 (0.95 discounts a
# 60-step turn to within 5% of never arriving) and epsilon 0.03 (at 0.1 the random +-6 rad/s commands
# kicked most exploring episodes out of the narrow goal, so Q-Batch saw few goal-reaching returns):
# seeds 0 and 1 reached X+ from all 100 starts (49 and 62 steps on average; PD controller: 75) by
# episodes 25 and 8.
LEARNERS["nfq-qbatch-rotate"] = dataclasses.replace(LEARNERS["nfq-qbatch"], gamma=0.98, epsilon=0.03)
# Dribble and ReceivePass start from the Rotate settings, with 50 and 20 hint states (each is repeated
# for every one of the 20 and 15 actions).
# Dribble: exploring episodes never reached its goal until they started near it (start_curriculum:
# 20 episodes) with a decision every 5 cycles (100 ms: a 20 ms command hardly changes the state).
# Even then, at gamma 0.98, seeds 0-3 reached only 8, 7, 54 and 23% success in 60 episodes. At 0.985
# the best evaluation (every 5 episodes) of seeds 0-3 reached 99, 90, 73, 100%. The reason: a 3 s
# dribble discounted at 0.98 per 20 ms is within 5% of never arriving. Going higher is bounded: at
# 0.99, never arriving (0.01 / (1 - gamma)) costs as much as losing the ball (1).
LEARNERS["nfq-qbatch-dribble"] = dataclasses.replace(LEARNERS["nfq-qbatch-rotate"], hint_to_goal=50, gamma=0.985,
                                                     action_repeat=5, start_curriculum=20)  # fmt: skip
# ReceivePass: on v0 (the learner also chose omega in {-1, 0, 1}) it reached <= 14% success (seed 0,
# 8-15 episodes, epsilon 0.1 or 0.03, 5 or 20 iterations) and 6-13% deciding every 5 cycles; so did
# NFQ offline from hand-coded episodes with 30% random actions (benchmarks/robot_offline.py). On v1
# (the heading faces the ball), 20 episodes, evaluated after each, these settings peaked at 44, 86,
# 42, 51% (seeds 0-3; hand-coded: 96%); epsilon 0.03 deciding every cycle at 31, 32% (seeds 0, 1),
# with (64, 64) hidden units and 400 epochs too (32%); these settings on v0 at 16% (seed 0). Deciding
# every 5 cycles lets a lateral command move the robot 4-15 cm; epsilon 0.2 tries other interceptions.
# Peaks scatter with the seed more than with these variants (20 episodes each): the mean of 3 fits
# (averaged_fits, robot.py's 5 seeds) reached a median 57% (deterministic) and 42% (stochastic),
# against 51% and 44%; Watkins Q(0.8) 66, 53, 79% (seeds 0-2); gamma 0.985 55 and 28% (seeds 0, 2);
# 60 hint states 47% (seed 2); the ball's crossing point and time to it as extra inputs 74, 40, 22,
# 34% (seeds 0-3). The budget was the limit, not these settings: given 150 episodes (benchmarks/robot.py,
# seeds 0-4), a single fit's deterministic curves first passed 90% at episodes 66-119 and the best
# policies reached the goal from 98, 98, 97, 96, 98% of the starts (hand-coded: 96%, 1.75 s); the
# stochastic twin's 97, 97, 91, 93, 91% (hand-coded 96%, 1.72 s). Those curves swung by 10-40 points
# from one episode to the next; the mean of the last 3 fits steadies them, and over 150 episodes it
# learns faster too: deterministic curves first pass 90% at episodes 23-52, stochastic at 34-77, and
# the best policies reach the goal from 98% of the starts on every deterministic seed, in 1.46-1.57 s,
# and 98, 98, 98, 96, 97% stochastic, in 1.44-1.57 s; on 100 held-out starts 94-97% (hand-coded 97%).
LEARNERS["nfq-qbatch-receive"] = dataclasses.replace(LEARNERS["nfq-qbatch-rotate"], hint_to_goal=20, action_repeat=5,
                                                     epsilon=0.2, averaged_fits=3)  # fmt: skip


@dataclass(frozen=True)
class ExperimentConfig:
    """One run: a task, a learner, a budget and a seed; round-trips through JSON."""

    task: str
    learner: LearnerConfig = field(default_factory=lambda: LEARNERS["nfq-qbatch"])
    episodes: int = 20
    seed: int = 0
    eval_every: int = 1
    stop_when_solved: bool = False

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), indent=2, sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> ExperimentConfig:
        raw = json.loads(text)
        learner = raw.pop("learner")
        params = learner.get("regressor_params", {})
        if "hidden_layer_sizes" in params:  # JSON has lists only; the regressor takes a tuple
            params["hidden_layer_sizes"] = tuple(params["hidden_layer_sizes"])
        return cls(learner=LearnerConfig(**learner), **raw)


@dataclass(frozen=True)
class EpisodeMetrics:
    """One row of the learning curve."""

    episode: int
    transitions: int
    interaction_seconds: float  # simulated seconds of real (non-synthetic) interaction so far
    episode_cost: float
    fqi_loss: float
    mean_test_cost: float
    success_rate: float
    failure_rate: float
    wall_seconds: float


def make_regressor(config: LearnerConfig, seed: int, n_features: int, input_ranges: np.ndarray | None = None) -> Any:
    """The unfitted regressor a learner config names (`n_features`: the regressor's inputs).

    GP parameters (``kernel`` spec or ``"cls2"``, ``hyperparameters`` ``"fixed"`` or
    ``"marginal_likelihood"``, ``length_scale_units``) are read by `brl_mujoco.learn.gp.gp_regressor_params`;
    `input_ranges` (the width of each input's range) is what ``length_scale_units="range"`` scales by.
    """
    params = dict(config.regressor_params)
    if config.regressor in ("gp", "local_gp"):
        from brl_mujoco.learn.gp import gp_regressor_params

        params = gp_regressor_params(params, n_features, input_ranges)
    if config.regressor == "neural":
        from brl_mujoco.learn.neural import NeuralQRegressor  # torch only when asked for

        return NeuralQRegressor(**{"random_state": seed, **params})
    if config.regressor == "extra_trees":
        from sklearn.ensemble import ExtraTreesRegressor

        return ExtraTreesRegressor(**{"random_state": seed, "n_jobs": 1, **params})
    if config.regressor == "gp":
        from sklearn.gaussian_process import GaussianProcessRegressor

        return GaussianProcessRegressor(**{"random_state": seed, **params})
    if config.regressor == "local_gp":
        from brl_mujoco.learn.gp import LocalGPRegressor

        return LocalGPRegressor(**{"random_state": seed, **params})
    raise ValueError(f"unknown regressor {config.regressor!r}; allowed: ['extra_trees', 'gp', 'local_gp', 'neural']")


def cost_to_go_bounds(spec: Any, gamma: float) -> tuple[float, float]:
    """The interval every discounted cost-to-go of the task lies in, at discount `gamma` per step.

    A return is a discounted sum of per-step costs (the step cost, or the goal's while a goal
    that is not terminal holds) plus at most one terminal cost (failure, or a terminal goal), so
    it lies in ``[min(0, c_lo / (1 - gamma)) + min(0, c_term), max(0, c_hi / (1 - gamma)) + max(0, c_term)]``
    with c_lo, c_hi the smallest and largest per-step cost. A decision held k steps sums k such
    steps, so the same interval bounds it.

    Raises:
        ValueError: for ``gamma >= 1``, where a cost-to-go of nonzero per-step costs is unbounded.
    """
    if not 0.0 <= gamma < 1.0:
        raise ValueError(f"bounded values need a discount in [0, 1), got gamma={gamma!r}")
    per_step = (spec.step_cost, spec.goal_cost)
    terminal = (spec.failure_cost, spec.goal_cost)
    low = min(0.0, min(per_step) / (1.0 - gamma)) + min(0.0, *terminal)
    high = max(0.0, max(per_step) / (1.0 - gamma)) + max(0.0, *terminal)
    return float(low), float(high)


def episode_seed(seed: int, k: int) -> int:
    """The environment and policy seed of episode `k` (0-based) of a run with `seed` (`brl replay` resets with it)."""
    return int(np.random.SeedSequence([seed, k]).generate_state(1)[0])


#: Exploration names of `LearnerConfig.exploration` and the `exploration_params` each takes (defaults).
EXPLORATIONS: dict[str, dict[str, float]] = {
    "epsilon_greedy": {},
    "boltzmann": {"temperature": 0.01},
    "ucb1": {"c": 0.01, "bins": 10},
    "gp_optimism": {"c": 0.1, "bins": 10},
}


def make_exploration(learner: LearnerConfig, fqi: FittedQIteration, spec: Any) -> tuple[Any, StateActionCounts | None]:
    """The exploring policy a learner config names, and the visit counts N(s, a) it reads (or None).

    The policies act on the learner's ``exploring_q_values`` where it has them (a model-based
    learner whose decision-time plans explore optimistically), else on its Q-values. The counts
    (a grid of ``bins`` cells per feature over the observation box) are the caller's to update
    with every collected episode. GP optimism uses the GP's predictive std of Q in cost form,
    argmin_a Q_mu - c Q_sigma / N(s, a); before the first fit Q_sigma is taken as 1.

    Raises:
        ValueError: unknown exploration or parameter, or GP optimism without a GP regressor.
    """
    name, given = learner.exploration, dict(learner.exploration_params)
    if name not in EXPLORATIONS:
        raise ValueError(f"unknown exploration {name!r}; allowed: {sorted(EXPLORATIONS)}")
    unknown = set(given) - set(EXPLORATIONS[name])
    if unknown:
        raise ValueError(f"unknown exploration_params {sorted(unknown)} for {name!r}; allowed: {sorted(EXPLORATIONS[name])}")
    p = {**EXPLORATIONS[name], **given}
    q_function = getattr(fqi, "exploring_q_values", fqi)
    if name == "epsilon_greedy":
        policy = EpsilonGreedyPolicy(q_function, learner.epsilon, decay_rate=learner.epsilon_decay,
                                     min_epsilon=learner.min_epsilon)  # fmt: skip
        return policy, None
    if name == "boltzmann":
        return BoltzmannPolicy(q_function, p["temperature"]), None
    counts = StateActionCounts(spec.observation_low, spec.observation_high, spec.n_actions, bins=int(p["bins"]))
    if name == "ucb1":
        return UCB1Policy(q_function, counts, c=p["c"]), counts
    if learner.regressor not in ("gp", "local_gp"):
        raise ValueError(f"exploration 'gp_optimism' needs a GP regressor ('gp' or 'local_gp'), got {learner.regressor!r}")

    def q_mean_std(obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        std = fqi.q_std(obs)
        return fqi.q_values(obs), (np.ones((len(obs), fqi.n_actions)) if std is None else std)

    return GPOptimismPolicy(q_mean_std, counts, c=p["c"]), counts


def failure_hint_states(spec: Any, n: int, rng: np.random.Generator, margin: float = 0.05) -> np.ndarray:
    """`n` failure states just past the edges that `spec`'s ``[working]`` table sets (`TaskSpec.failure_edges`).

    Each state lies in a slab `margin` times that feature's working range deep beyond one such
    bound (sides drawn uniformly), its other features uniform in the working set. The
    observation box's edges are not among them: there the task sets no failure of its own.
    """
    if n == 0:
        return np.empty((0, spec.n_features))
    edges, periodic = spec.failure_edges, _periodic(spec)
    sides = [(f, bound, sign) for f in np.flatnonzero(~periodic)
             for bound, sign in ((edges.low[f], -1.0), (edges.high[f], 1.0)) if np.isfinite(bound)]  # fmt: skip
    if not sides:
        raise ValueError("hint_to_failure needs a failure edge: a finite bound in the task's [working] table")
    low, high = spec.working.low, spec.working.high
    states = rng.uniform(low, high, size=(n, spec.n_features))
    for i, side in enumerate(rng.integers(0, len(sides), n)):
        f, bound, sign = sides[side]
        states[i, f] = bound + sign * margin * (1.0 - rng.random()) * (high[f] - low[f])  # depth in (0, margin]
    return states


def _periodic(spec: Any) -> np.ndarray:
    """Which of the task's state features are angles (the transition models wrap their differences)."""
    from brl_mujoco.envs.domains import get_domain
    from brl_mujoco.envs.task import TaskFeatures

    return TaskFeatures(spec, get_domain(spec.domain)).periodic


def _model_based(fqi: Any, model: dict[str, Any], spec: Any, seed: int, *, action_repeat: int = 1,
                 gamma: float = 1.0) -> Any:  # fmt: skip
    """`fqi` (or the acceptance gate around it) wrapped in model learning and planning, with the task's
    (not learned) cost and terminal sets.

    With a decision period k > 1 the model learns one decision per transition (it is fitted on
    `Batch.decisions`) and only sees where a hold ends; such a transition is costed as if the
    set its end state lies in had held for the whole hold (``sum_{i<k} gamma^i`` step or goal
    costs), and a terminal one pays its terminal cost once.
    """
    from brl_mujoco.envs.task import Outcome
    from brl_mujoco.learn.model_based import ModelBasedFQI

    hold = float(sum(gamma**i for i in range(action_repeat)))

    def outcome(states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        o = Outcome.of(spec, states)
        return np.where(o.terminal, o.cost, hold * o.cost), o.terminal  # hold == 1 without a decision period

    return ModelBasedFQI.from_config(fqi, model, outcome, periodic=_periodic(spec), observation_low=spec.observation_low,
                                     observation_high=spec.observation_high, start_low=spec.start.low,
                                     start_high=spec.start.high, seed=seed)  # fmt: skip


ACCEPTANCE_KEYS = {"model": "gp", "params": {}, "n_starts": 500, "starts": "visited", "quorum": None}
ACCEPTANCE_STARTS = ("visited", "evaluation")


def _acceptance_gated(fqi: FittedQIteration, learner: LearnerConfig, spec: Any, seed: int) -> Any:
    """`fqi` behind `LearnerConfig.acceptance`'s gate, scored by the task's evaluation costs."""
    from brl_mujoco.envs.task import FAILURE, GOAL, Outcome
    from brl_mujoco.learn.acceptance import AcceptanceGatedFQI
    from brl_mujoco.learn.model_based import make_transition_model

    if not isinstance(learner.acceptance, dict) or set(learner.acceptance) - set(ACCEPTANCE_KEYS):
        raise ValueError(f"acceptance must be a dict with keys from {sorted(ACCEPTANCE_KEYS)}, "
                         f"got {learner.acceptance!r}")  # fmt: skip
    if learner.action_repeat != 1:
        raise ValueError("acceptance is not implemented with action_repeat > 1")
    config = {**ACCEPTANCE_KEYS, **learner.acceptance}
    n_starts = check_integer(config["n_starts"], "n_starts", context="acceptance: ")
    if config["starts"] not in ACCEPTANCE_STARTS:
        raise ValueError(f"acceptance starts must be one of {list(ACCEPTANCE_STARTS)}, got {config['starts']!r}")
    if not isinstance(config["params"], dict):
        raise TypeError(f"acceptance params must be a dict of the model's keyword arguments, got {config['params']!r}")
    try:
        model = make_transition_model(config["model"], {"random_state": seed, **config["params"]}, periodic=_periodic(spec),
                                      action_features=spec.actions)  # fmt: skip
    except TypeError as e:
        raise ValueError(f"acceptance params: {e}") from None
    test = spec.evaluation

    def outcome(states: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        o = Outcome.of(spec, states)  # the Evaluator's costs: none in the goal, failure_cost for a failed path
        return np.where(o.entered == GOAL, 0.0, test.step_cost), o.terminal, o.entered == FAILURE

    def visited_starts(batch: Batch, rng: np.random.Generator) -> np.ndarray:
        visited = batch.real().obs
        return np.concatenate([rng.uniform(spec.start.low, spec.start.high, size=(n_starts, spec.n_features)),
                               visited[rng.integers(0, len(visited), n_starts)]])  # fmt: skip

    test_low, test_high = test.start_states.min(axis=0), test.start_states.max(axis=0)

    def evaluation_starts(batch: Batch, rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(test_low, test_high, size=(2 * n_starts, spec.n_features))

    starts = evaluation_starts if config["starts"] == "evaluation" else visited_starts
    return AcceptanceGatedFQI(fqi, model, outcome, starts, horizon=test.horizon, failure_cost=test.failure_cost,
                              observation_low=spec.observation_low, observation_high=spec.observation_high,
                              random_state=seed, quorum=config["quorum"])  # fmt: skip


class Experiment:
    """A growing-batch run, one episode at a time (`run_episode`), or to its budget (`run`)."""

    def __init__(self, config: ExperimentConfig):
        self.config = config
        learner = config.learner
        self.spec = spec = get_spec(config.task)
        check_integer(config.episodes, "episodes", context="ExperimentConfig: ")
        check_integer(config.eval_every, "eval_every", context="ExperimentConfig: ", note="episodes")
        check_integer(learner.start_curriculum, "start_curriculum", 0, note="episodes; 0: off")
        # Goal states inside the working set (itself inside the observation box): failure wins over
        # the goal, so a hint outside it would label a failure state cost-to-go 0.
        self._goal_low = np.maximum(spec.goal.low, spec.working.low)
        self._goal_high = np.minimum(spec.goal.high, spec.working.high)
        if (learner.hint_to_goal or learner.start_curriculum) and np.any(self._goal_low > self._goal_high):
            bad = [f for f, empty in zip(spec.features, self._goal_low > self._goal_high) if empty]
            raise ValueError(f"{config.task}'s goal and working set do not overlap in {bad}: hint_to_goal and "
                             f"start_curriculum need goal states; set them to 0")  # fmt: skip
        self.evaluator = Evaluator(config.task, seed=config.seed, action_repeat=learner.action_repeat)  # validates it
        self.env = gym.make(config.task)
        check_integer(learner.hint_to_goal, "hint_to_goal", 0, note="goal states; 0: off")
        check_integer(learner.hint_to_failure, "hint_to_failure", 0, note="failure states; 0: off")
        rng = np.random.default_rng([config.seed, 2**31])
        goal = rng.uniform(self._goal_low, self._goal_high, size=(learner.hint_to_goal, spec.n_features))
        failure = failure_hint_states(spec, learner.hint_to_failure, np.random.default_rng([config.seed, 2**31 + 1]))
        hints = np.concatenate([goal, failure]) if len(goal) + len(failure) else None
        hint_costs = np.repeat([0.0, spec.failure_cost], [len(goal), len(failure)])
        n_inputs = spec.n_features + (spec.actions.shape[1] if learner.action_encoding == "input" else 0)
        ranges = spec.observation_high - spec.observation_low  # per input: the observation box, then the actions
        if learner.action_encoding == "input":
            ranges = np.concatenate([ranges, np.ptp(spec.actions, axis=0)])
        self.fqi = FittedQIteration(
            make_regressor(learner, config.seed, n_inputs, ranges), spec.n_actions, objective="cost",
            update_rule=make_update_rule(learner.update_rule, **learner.update_params),
            gamma=learner.gamma**learner.action_repeat,
            n_iterations=learner.iterations_per_episode, action_encoding=learner.action_encoding,
            action_features=spec.actions, hint_states=hints, averaged_fits=learner.averaged_fits,
            hint_targets=hint_costs if len(failure) else None,
            value_bounds=cost_to_go_bounds(spec, learner.gamma) if learner.bounded_values else None,
        )  # fmt: skip
        if learner.acceptance:
            self.fqi = _acceptance_gated(self.fqi, learner, spec, config.seed)
        if learner.model:  # plans in a learned model; self.batch stays real-only
            self.fqi = _model_based(self.fqi, learner.model, spec, config.seed, action_repeat=learner.action_repeat,
                                    gamma=learner.gamma)  # fmt: skip
        self.exploration, self.counts = make_exploration(learner, self.fqi, spec)
        self.batch = Batch.empty(spec.n_features)
        self.metrics: list[EpisodeMetrics] = []
        self.best: EpisodeMetrics | None = None
        self.best_state: Any = None  # what `snapshot` returned for the best policy
        self.solved_at: EpisodeMetrics | None = None
        self._wall = 0.0
        self._replayed: list[Batch] = []  # saved episodes that `restore` feeds to `run_episode`

    @property
    def episode(self) -> int:
        return len(self.metrics)

    def _collect(self, k: int) -> Batch:
        if k < len(self._replayed):
            return self._replayed[k]
        random = k < self.config.learner.random_episodes
        if random:
            def policy(obs, rng):
                return rng.integers(0, self.spec.n_actions, len(obs))
        else:
            policy = self.exploration
        seed = episode_seed(self.config.seed, k)
        return collect_episodes(self.env, policy, 1, seed=seed, initial_states=self._curriculum_start(k, seed),
                                action_repeat=self.config.learner.action_repeat)  # fmt: skip

    def _curriculum_start(self, k: int, seed: int) -> np.ndarray | None:
        """Episode k's start state under `LearnerConfig.start_curriculum` (None: the task's own reset)."""
        n = self.config.learner.start_curriculum
        if k >= n:
            return None
        centre = (self._goal_low + self._goal_high) / 2
        x = np.random.default_rng([seed, 1]).uniform(self.spec.start.low, self.spec.start.high)
        return (centre + (k + 1) / n * (x - centre))[None]  # inside the working set: both ends are

    def run_episode(self, snapshot: Callable[[FittedQIteration], Any] | None = None,
                    evaluate: bool | None = None,
                    on_iteration: Callable[[int, float], None] | None = None) -> EpisodeMetrics:  # fmt: skip
        """Collect one episode, refit, evaluate; returns (and keeps) the episode's metrics.

        Args:
            snapshot: called with the learner when it becomes the best policy; its result is
                kept as `best_state` (the CLI saves the policy's weights there).
            evaluate: evaluate this episode (default: every `eval_every` episodes and the last).
            on_iteration: called as ``on_iteration(i, loss)`` after each fitted-Q iteration.
        """
        start = time.perf_counter()
        k = self.episode
        episode = self._collect(k)
        self.batch = self.batch.append(episode)
        if self.counts is not None:
            self.counts.add(episode.obs, episode.action)
        if k >= self.config.learner.random_episodes and hasattr(self.exploration, "decay"):
            self.exploration.decay()
        learner = self.config.learner
        self.fqi.update(self.batch.decisions(learner.action_repeat, learner.gamma), on_iteration=on_iteration)
        if evaluate is None:
            evaluate = (k + 1) % self.config.eval_every == 0 or k + 1 == self.config.episodes
        result = self.evaluator(GreedyPolicy(self.fqi)) if evaluate else None
        self._wall += time.perf_counter() - start
        real = int(len(self.batch) - self.batch.n_synthetic)
        m = EpisodeMetrics(
            episode=k + 1, transitions=len(self.batch), interaction_seconds=real * self.spec.control_period,
            episode_cost=float(episode.cost.sum()), fqi_loss=self.fqi.losses_[-1],
            mean_test_cost=result.mean_test_cost if result else float("nan"),
            success_rate=result.success_rate if result else float("nan"),
            failure_rate=result.failure_rate if result else float("nan"), wall_seconds=self._wall,
        )  # fmt: skip
        self.metrics.append(m)
        if result is not None:
            self._keep_best(m, result, snapshot)
        return m

    def _keep_best(self, m: EpisodeMetrics, result: EvaluationResult, snapshot) -> None:
        if result.solved and self.solved_at is None:
            self.solved_at = m
        if self.best is None or m.mean_test_cost < self.best.mean_test_cost:
            self.best = m
            self.best_state = snapshot(self.fqi) if snapshot is not None else None

    def restore(self, batch: Batch, metrics: Sequence[EpisodeMetrics], *, regressors: list[Any] | None = None,
                losses: Sequence[float] = (), snapshot: Callable[[FittedQIteration], Any] | None = None,
                best_state: Any = None) -> None:  # fmt: skip
        """Put a fresh experiment where a saved run stood after ``len(metrics)`` episodes (``--resume``).

        With `regressors` (the saved fitted Q-function of a plain `FittedQIteration`, and `losses`
        its FQI losses) the learner is set back as saved. Without, the learning steps are replayed:
        `run_episode` runs once per saved episode, fed that episode instead of collecting one and
        not evaluating. A run being a pure function of its config, this rebuilds the identical
        Q-function (and model, for a model-based learner), so regressors with no pickle-free state
        (extra trees, GPs) resume exactly; `snapshot` is then called on the learner at the best
        episode (its result becomes `best_state`).

        Args:
            batch: the run's batch after those episodes (only its real episodes are replayed).
            metrics: the saved metrics, one per episode, in order.
            regressors, losses: the saved ``fqi.regressors_`` and ``fqi.losses_``.
            snapshot, best_state: the best policy's state, or how to take it during a replay.
        """
        if self.metrics:
            raise RuntimeError("restore needs a fresh Experiment (no episode run yet)")
        episodes = list(batch.real().episodes())
        if len(episodes) != len(metrics):
            raise ValueError(f"restore: the batch holds {len(episodes)} episodes but there are {len(metrics)} metrics")
        evaluated = [m for m in metrics if not np.isnan(m.mean_test_cost)]
        best = None
        for m in evaluated:  # the same rule as `_keep_best`
            if best is None or m.mean_test_cost < best.mean_test_cost:
                best = m
        if regressors is None:
            self._replayed = episodes
            try:
                for m in metrics:
                    self.run_episode(evaluate=False)
                    if best is not None and m.episode == best.episode and snapshot is not None:
                        best_state = snapshot(self.fqi)
            finally:
                self._replayed = []
        else:
            self.batch = batch
            self.fqi.regressors_, self.fqi.losses_ = list(regressors), list(losses)
            self.fqi.n_updates_ = len(self.fqi.losses_)
            counts = self.counts  # visit counts, where the exploration keeps them
            for k, episode in enumerate(episodes):  # the exploration state of `run_episode`
                if counts is not None:
                    counts.add(episode.obs, episode.action)
                if k >= self.config.learner.random_episodes and hasattr(self.exploration, "decay"):
                    self.exploration.decay()
        self.metrics = list(metrics)
        self.best, self.best_state = best, best_state
        self.solved_at = next((m for m in evaluated if m.success_rate == 1.0), None)
        self._wall = metrics[-1].wall_seconds if metrics else 0.0

    def run(self, on_episode: Callable[[EpisodeMetrics], None] | None = None) -> list[EpisodeMetrics]:
        """Run the remaining episodes of the budget (stopping early if solved and asked to)."""
        while self.episode < self.config.episodes:
            m = self.run_episode()
            if on_episode is not None:
                on_episode(m)
            if self.config.stop_when_solved and self.solved_at is not None:
                break
        return self.metrics

    def close(self) -> None:
        self.env.close()
        self.evaluator.close()
