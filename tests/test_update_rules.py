"""Update rules on hand-made episodes with targets worked out by hand, and FQI's wiring."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.dummy import DummyRegressor
from sklearn.ensemble import ExtraTreesRegressor, RandomForestRegressor
from sklearn.tree import DecisionTreeRegressor

from brl_mujoco.data import Batch
from brl_mujoco.learn import FittedQIteration, make_update_rule, n_step, q_batch, q_learning, watkins_q_lambda

GAMMA = 0.5


def episode_a() -> tuple[Batch, np.ndarray]:
    """Three steps ending in a terminal: costs 0.1, 0.2, 0.3; actions 0, 1, 1."""
    obs = np.arange(4, dtype=np.float32)[:, None]
    batch = Batch.from_episode(obs, np.array([0, 1, 1]), np.array([0.1, 0.2, 0.3]), terminal=True)
    next_q = np.array([[5.0, 2.0], [1.0, 4.0], [9.0, 9.0]])  # Q(s1), Q(s2), Q(s3) (s3 is terminal)
    return batch, next_q


def episode_b() -> tuple[Batch, np.ndarray]:
    """One step cut by the time limit: it still bootstraps."""
    batch = Batch.from_episode(np.array([[10.0], [11.0]], dtype=np.float32), np.array([0]), np.array([1.0]),
                               truncated=True)  # fmt: skip
    return batch, np.array([[3.0, 4.0]])


def both() -> tuple[Batch, np.ndarray]:
    (a, qa), (b, qb) = episode_a(), episode_b()
    return a.append(b), np.vstack([qa, qb])


@pytest.mark.parametrize(
    "rule, expected",
    [
        # y = c + gamma min_a Q(s', a); terminal: y = c
        (q_learning, [0.1 + 0.5 * 2, 0.2 + 0.5 * 1, 0.3, 1 + 0.5 * 3]),
        # backwards: y2 = 0.3; y1 = 0.2 + 0.5 min(1, 0.3) = 0.35; y0 = 0.1 + 0.5 min(2, 0.35) = 0.275
        (q_batch, [0.275, 0.35, 0.3, 2.5]),
        # y0 = 0.1 + 0.5 * 0.2 + 0.25 min Q(s2) = 0.45; y1 = 0.2 + 0.5 * 0.3 (terminal after) = 0.35
        (n_step(2), [0.45, 0.35, 0.3, 2.5]),
        # a2 = 1 is exploratory at s2 (greedy 0): y1 = 0.2 + 0.5 * 1 = 0.7; a1 = 1 is greedy at s1:
        # y0 = 0.1 + 0.5 ((1 - 0.5) * 2 + 0.5 * 0.7) = 0.775
        (watkins_q_lambda(0.5), [0.775, 0.7, 0.3, 2.5]),
    ],
)
def test_rules_on_hand_made_episodes(rule, expected):
    batch, next_q = both()
    np.testing.assert_allclose(rule(batch, next_q, GAMMA, True), expected)


def test_rules_maximise_rewards():
    batch, next_q = both()
    # rewards are -cost; the best successor is the max: y = -1 + 0.5 * 4 for the truncated step
    np.testing.assert_allclose(q_learning(batch, next_q, GAMMA, False), [-0.1 + 0.5 * 5, -0.2 + 0.5 * 4, -0.3, 1.0])
    # q_batch: y2 = -0.3; y1 = -0.2 + 0.5 max(4, -0.3) = 1.8; y0 = -0.1 + 0.5 max(5, 1.8) = 2.4
    np.testing.assert_allclose(q_batch(batch, next_q, GAMMA, False), [2.4, 1.8, -0.3, 1.0])


def test_n_step_1_and_watkins_0_are_q_learning():
    batch, next_q = both()
    expected = q_learning(batch, next_q, GAMMA, True)
    np.testing.assert_allclose(n_step(1)(batch, next_q, GAMMA, True), expected)
    np.testing.assert_allclose(watkins_q_lambda(0.0)(batch, next_q, GAMMA, True), expected)


def test_rule_errors():
    batch, next_q = both()
    with pytest.raises(ValueError, match="shape"):
        q_learning(batch, next_q[:2], GAMMA, True)
    with pytest.raises(ValueError, match="non-finite"):
        q_batch(batch, np.full_like(next_q, np.nan), GAMMA, True)
    with pytest.raises(ValueError, match="allowed"):
        make_update_rule("sarsa")
    with pytest.raises(ValueError, match="integer >= 1"):
        make_update_rule("n_step", n=0)
    with pytest.raises(ValueError, match="no parameters"):
        make_update_rule("q_batch", lam=0.3)


def chain_batch(length: int = 6) -> Batch:
    """A corridor walked right to the goal: states 0..length, cost 1 a step, goal terminal."""
    obs = np.arange(length + 1, dtype=np.float32)[:, None]
    costs = np.ones(length)
    costs[-1] = 0.0
    return Batch.from_episode(obs, np.ones(length, dtype=np.int64), costs, terminal=True)


@pytest.mark.parametrize("initial", [10.0, 0.0])
def test_q_batch_propagates_an_episode_in_one_iteration_q_learning_does_not(initial):
    """The thesis's point: where the current Q over-estimates the cost-to-go (as a fitted Q
    does before the goal is first reached), one Q-Batch iteration carries the goal back to
    the start; from an optimistic Q = 0 it is Q-learning."""
    batch = chain_batch()
    x = np.zeros((2, 2))
    results = {}
    for name, rule in (("q_batch", q_batch), ("q_learning", q_learning)):
        fqi = FittedQIteration(DecisionTreeRegressor(), 2, objective="cost", update_rule=rule, gamma=1.0,
                               n_iterations=1, action_encoding="input")  # fmt: skip
        fqi.regressors_ = [DummyRegressor(strategy="constant", constant=initial).fit(x, [initial, initial])]
        fqi.update(batch)
        results[name] = fqi.q_values(batch.obs.astype(float))[:, 1]
    one_step = [1 + initial] * 5 + [0]  # one step of lookahead only
    np.testing.assert_allclose(results["q_learning"], one_step)
    # True cost-to-go of walking right from state s: 5 - s, then 0 at the last step.
    np.testing.assert_allclose(results["q_batch"], [5, 4, 3, 2, 1, 0] if initial else one_step)


def test_restart_drops_the_fit_not_its_history_and_q_batch_starts_from_its_value():
    batch = chain_batch()
    obs = batch.obs.astype(float)
    fqi = FittedQIteration(DecisionTreeRegressor(), 2, objective="cost", update_rule=q_batch, gamma=1.0,
                           n_iterations=1)  # fmt: skip
    fqi.update(batch)  # from Q = 0: one step of lookahead
    losses = list(fqi.losses_)
    fqi.restart(10.0)
    assert fqi.regressors_ is None and fqi.losses_ == losses and fqi.n_updates_ == 1
    np.testing.assert_array_equal(fqi.q_values(obs), 10.0)
    fqi.update(batch)  # from the pessimistic 10, as the test above: the episode's returns at once
    np.testing.assert_allclose(fqi.q_values(obs)[:, 1], [5, 4, 3, 2, 1, 0])
    assert fqi.n_updates_ == len(fqi.losses_) == 2
    fqi.reset()
    np.testing.assert_array_equal(fqi.q_values(obs), 0.0)
    for bad in (np.nan, np.inf, True, "1"):
        with pytest.raises(ValueError, match="restart: value must be a finite number"):
            fqi.restart(bad)


def random_steps() -> Batch:
    """200 one-step episodes on the chain, both actions (1: right, 0: left), from random states."""
    rng = np.random.default_rng(0)
    obs = rng.integers(0, 6, 200).astype(np.float32)
    act = rng.integers(0, 2, 200)
    nxt = np.clip(obs + np.where(act == 1, 1, -1), 0, 6)
    return Batch.from_arrays(obs=obs[:, None], action=act, cost=np.where(nxt == 6, 0.0, 1.0), next_obs=nxt[:, None],
                             terminal=nxt == 6, truncated=nxt != 6, episode_id=np.arange(200),
                             step=np.zeros(200, np.int64))  # fmt: skip


def test_fqi_converges_to_cost_to_go_with_both_encodings():
    batch = chain_batch().append(random_steps())
    for encoding in ("input", "per_action"):
        fqi = FittedQIteration(DecisionTreeRegressor(), 2, objective="cost", gamma=1.0, n_iterations=8,
                               action_encoding=encoding)  # fmt: skip
        fqi.fit(batch)
        q = fqi.q_values(np.arange(6, dtype=float)[:, None])
        np.testing.assert_allclose(q[:, 1], [5, 4, 3, 2, 1, 0])
        assert np.all(fqi.greedy_actions(np.arange(6, dtype=float)[:, None]) == 1)
        assert fqi.n_updates_ == 8 and len(fqi.losses_) == 8


@pytest.mark.parametrize("n_threads", [1, 2])
def test_per_action_neural_fits_together_as_one_by_one(n_threads):
    """One network per action: NeuralQRegressor.fit_many fits them together (FQI picks it up
    from the class); the Q-function is the one of fitting each action's network alone."""
    from brl_mujoco.learn.neural import NeuralQRegressor

    class OneByOne(NeuralQRegressor):
        fit_many = None  # FQI then fits each action's clone on its own

    batch = chain_batch().append(random_steps())
    make = {"hidden_layer_sizes": (8,), "n_epochs": 30, "random_state": 0, "n_threads": n_threads}
    fits = [FittedQIteration(cls(**make), 2, objective="cost", gamma=0.9, n_iterations=3,
                             action_encoding="per_action").fit(batch) for cls in (NeuralQRegressor, OneByOne)]  # fmt: skip
    x = np.linspace(-1, 7, 50)[:, None]
    np.testing.assert_array_equal(fits[0].q_values(x), fits[1].q_values(x))
    assert fits[0].losses_ == fits[1].losses_
    assert len(np.unique(fits[0].q_values(x))) > 2


@pytest.mark.parametrize("encoding", ["input", "per_action"])
@pytest.mark.parametrize("forest", [ExtraTreesRegressor, RandomForestRegressor])
def test_forest_q_values_are_the_forests_own_predictions_bit_for_bit(forest, encoding):
    """FQI sums a forest's trees itself (joblib's per-tree set-up is most of a forest's predict
    time); the values must be exactly scikit-learn's."""
    fqi = FittedQIteration(forest(n_estimators=7, random_state=0), 2, objective="cost", gamma=0.9,
                           n_iterations=3, action_encoding=encoding)  # fmt: skip
    fqi.fit(chain_batch().append(random_steps()))
    obs = np.random.default_rng(1).uniform(-1, 7, (50, 1))
    if encoding == "input":
        own = fqi.regressors_[0].predict(fqi.encode(np.repeat(obs, 2, axis=0), np.tile([0, 1], 50))).reshape(50, 2)
    else:
        own = np.stack([reg.predict(obs) for reg in fqi.regressors_], axis=1)
    assert np.array_equal(fqi.q_values(obs), own)
    assert len(np.unique(own)) > 2, "a forest that predicts a constant would prove nothing"
    with pytest.raises(ValueError, match="features"):  # still scikit-learn's check of the inputs
        fqi.regressors_[0].predict(np.zeros((1, 5)))
    with pytest.raises(ValueError, match="features"):
        fqi.q_values(np.zeros((1, 5 if encoding == "per_action" else 4)))


def test_fqi_refits_a_fresh_clone_and_validates():
    batch = chain_batch()
    template = DecisionTreeRegressor(max_depth=3)
    fqi = FittedQIteration(template, 2, objective="cost", n_iterations=2)
    fqi.fit(batch)
    assert not hasattr(template, "tree_"), "the template regressor is never fitted itself"
    assert fqi.regressors_[0] is not template
    with pytest.raises(ValueError, match="objective"):
        FittedQIteration(template, 2, objective="profit")
    with pytest.raises(ValueError, match="empty batch"):
        fqi.update(Batch.empty(1))
    one_step = FittedQIteration(template, 2, objective="cost", action_encoding="per_action").fit(
        Batch.from_episode(np.zeros((2, 1), np.float32), np.array([0]), np.array([1.0]), terminal=True))
    np.testing.assert_allclose(one_step.q_values(np.zeros((3, 1))), 2.0)  # nothing to fit: flat, past the one target
    with pytest.raises(ValueError, match=r"one cost to go per hint state \(3\), got shape \(2,\)"):
        FittedQIteration(template, 2, objective="cost", hint_states=np.zeros((3, 1)), hint_targets=[0.0, 1.0])
    with pytest.raises(ValueError, match=r"per hint state \(0\)"):
        FittedQIteration(template, 2, objective="cost", hint_targets=[0.0])
    with pytest.raises(ValueError, match=r"0\.\.2"):
        FittedQIteration(template, 3, objective="cost").fit(
            Batch.from_episode(np.zeros((2, 1), np.float32), np.array([5]), np.array([1.0]), terminal=True)
        )


def test_update_reports_each_iteration():
    calls = []
    fqi = FittedQIteration(DecisionTreeRegressor(), 2, objective="cost", n_iterations=3)
    fqi.update(chain_batch(), on_iteration=lambda i, loss: calls.append((i, loss)))
    assert [i for i, _ in calls] == [0, 1, 2] and [loss for _, loss in calls] == fqi.losses_


@pytest.mark.parametrize("encoding", ["input", "per_action"])
def test_averaged_fits_average_targets_and_policy_over_the_latest_fits(encoding):
    """averaged_fits=2 is Averaged-DQN: every target and the Q-function are the mean of the last
    two fits, rebuilt here fit by fit with a plain FittedQIteration."""
    rng = np.random.default_rng(1)
    obs = rng.integers(0, 6, 60).astype(np.float32)
    act = rng.integers(0, 2, 60)
    nxt = np.clip(obs + np.where(act == 1, 1, -1), 0, 6)
    batch = Batch.from_arrays(obs=obs[:, None], action=act, cost=np.where(nxt == 6, 0.0, 1.0), next_obs=nxt[:, None],
                              terminal=nxt == 6, truncated=nxt != 6, episode_id=np.arange(60),
                              step=np.zeros(60, np.int64))  # fmt: skip
    make = {"regressor": DecisionTreeRegressor(max_depth=2, random_state=0), "n_actions": 2, "objective": "cost",
            "gamma": 0.9, "action_encoding": encoding}  # fmt: skip
    averaged = FittedQIteration(**make, n_iterations=4, averaged_fits=2).fit(batch)

    single = FittedQIteration(**make, n_iterations=1)
    fits: list[list] = []

    def mean_q(x: np.ndarray) -> np.ndarray:
        if not fits:
            return np.zeros((len(x), 2))
        qs = []
        for fit in fits[-2:]:
            single.regressors_ = fit
            qs.append(single.q_values(x))
        return np.mean(qs, axis=0)

    for _ in range(4):
        targets = q_learning(batch, mean_q(batch.next_obs.astype(float)), 0.9, True)
        fits.append(single._fit_regressors(batch.obs.astype(float), batch.action, targets))
    x = np.arange(7, dtype=float)[:, None]
    np.testing.assert_allclose(averaged.q_values(x), mean_q(x))
    assert len(averaged.regressors_) == 2 * averaged.regressors_per_fit
    # Depth-2 trees cannot fit the 6-step chain: the averaged Q differs from the last fit alone.
    single.regressors_ = fits[-1]
    assert not np.allclose(averaged.q_values(x), single.q_values(x))
    with pytest.raises(ValueError, match="averaged_fits"):
        FittedQIteration(**make, averaged_fits=0)


@pytest.mark.parametrize("rule", [q_learning, q_batch])
def test_value_bounds_clip_the_successor_values_not_the_policys(rule):
    """A Q fitted below the cost-to-go range (a constant -5, as a net extrapolating past 0) reaches
    the update rule clipped to the bounds; the Q-function the policy reads stays unclipped."""
    batch, _ = both()
    make = {"regressor": DummyRegressor(strategy="constant", constant=-5.0), "n_actions": 2, "objective": "cost",
            "gamma": GAMMA}  # fmt: skip
    seen = []

    def spy(b, next_q, gamma, minimize):
        seen.append((next_q, rule(b, next_q, gamma, minimize)))
        return seen[-1][1]

    bounded = FittedQIteration(**make, update_rule=spy, n_iterations=2, value_bounds=(0.0, 10.0)).fit(batch)
    np.testing.assert_array_equal(seen[-1][0], np.zeros((len(batch), 2)))  # -5 clipped up to 0
    # From successors worth 0 both rules give the costs (episode a's terminal, b's truncation).
    np.testing.assert_allclose(seen[-1][1], [0.1, 0.2, 0.3, 1.0])
    np.testing.assert_array_equal(bounded.q_values(batch.obs.astype(float)), np.full((len(batch), 2), -5.0))
    FittedQIteration(**make, update_rule=spy, n_iterations=2).fit(batch)
    np.testing.assert_array_equal(seen[-1][0], np.full((len(batch), 2), -5.0))
    np.testing.assert_allclose(seen[-1][1], [0.1 - 2.5, 0.2 - 2.5, 0.3, 1.0 - 2.5])  # without: below 0
    for bad in [(1.0, 0.0), (0.0, float("inf")), "ab", (0.0, 1.0, 2.0), 3.0]:
        with pytest.raises(ValueError, match="value_bounds"):
            FittedQIteration(**make, value_bounds=bad)


@pytest.mark.parametrize("encoding", ["input", "per_action"])
def test_hint_states_reach_a_regressor_without_a_hint_parameter_as_rows_of_every_fit(encoding):
    """Extra-Trees has no ``hint_to_goal`` of its own: the hints are appended to its fits, with every
    action, at their cost to go (-2 here, a value no transition of the chain can give)."""
    hinted = FittedQIteration(ExtraTreesRegressor(n_estimators=5, random_state=0), 2, objective="cost", gamma=0.9,
                              n_iterations=3, action_encoding=encoding, hint_states=np.array([[-3.0]]),
                              hint_targets=np.array([-2.0])).fit(chain_batch().append(random_steps()))  # fmt: skip
    plain = FittedQIteration(ExtraTreesRegressor(n_estimators=5, random_state=0), 2, objective="cost", gamma=0.9,
                             n_iterations=3, action_encoding=encoding).fit(chain_batch().append(random_steps()))  # fmt: skip
    np.testing.assert_array_equal(hinted.q_values(np.array([[-3.0]])), [[-2.0, -2.0]])
    assert (plain.q_values(np.array([[-3.0]])) > 0).all()  # without them: the chain's costs, extrapolated
    assert (hinted.q_values(np.array([[3.0]])) > 0).all()  # the data's own states keep theirs
    wrong = FittedQIteration(ExtraTreesRegressor(n_estimators=2), 2, objective="cost", action_encoding=encoding,
                             hint_states=np.zeros((3, 2)))  # fmt: skip
    with pytest.raises(ValueError, match=r"hint_states must have the batch's 1 state features per row, got shape \(3, 2\)"):
        wrong.fit(chain_batch())


@pytest.mark.parametrize("bounds", [None, (0.0, 50.0)])
def test_per_action_fits_value_an_untried_action_at_the_worst_target_and_greedy_avoids_it(bounds):
    """The chain walks right (action 1) only: action 0 has no data, so it gets no fit of its own and is worth more
    than the batch's worst cost to go (the upper value bound, else the worst target plus the targets' spread)."""
    batch = chain_batch()
    fqi = FittedQIteration(DecisionTreeRegressor(max_depth=3), 2, objective="cost", action_encoding="per_action",
                           n_iterations=3, value_bounds=bounds).fit(batch)  # fmt: skip
    q = fqi.q_values(batch.obs)
    worst = 50.0 if bounds else 2 * q[:, 1].max() - q[:, 1].min()  # the targets are the fit's values here
    np.testing.assert_allclose(q[:, 0], worst)
    assert q[:, 1].max() < worst and (fqi.greedy_actions(batch.obs) == 1).all()
    tried = batch
    for start in (2.0, 3.0):  # two steps left
        tried = tried.append(Batch.from_episode(np.array([[start], [start - 1]], np.float32), np.array([0]),
                                                np.array([1.0])))  # fmt: skip
    assert not np.allclose(fqi.fit(tried).q_values(tried.obs)[:, 0], worst)  # twice tried: fitted
