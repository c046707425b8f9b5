"""The UAV study's multi-network: its online LM, its selection criteria, and the whole learner."""
import numpy as np
import pytest
import torch
from torch.func import functional_call, jacrev

from flexid.errors import ConfigError
from flexid.online.multinet import (OFFLINE, ONLINE, MultiNetwork, Selector, TanhNARX, lm_iterations,
                                   reference_lm_iterations, switching_count)


def test_jacobian_matches_autograd():
    rng = np.random.default_rng(0)
    net = TanhNARX(6, 4, 3, rng)
    net.theta += rng.normal(0, 0.3, net.n_params)
    X = rng.normal(size=(5, 6))
    prediction, hidden = net.forward(X)
    torch_net = net.to_torch()
    params = {k: v.detach() for k, v in torch_net.named_parameters()}
    full = jacrev(lambda p: functional_call(torch_net, p, (torch.from_numpy(X),)))(params)
    expected = torch.cat([full[k].reshape(15, -1) for k in ("0.weight", "0.bias", "2.weight", "2.bias")], 1)
    np.testing.assert_allclose(net.jacobian(X, hidden), expected.numpy(), atol=1e-12)
    np.testing.assert_allclose(prediction, torch_net(torch.from_numpy(X)).detach().numpy(), atol=1e-12)


@pytest.mark.parametrize("anchor", [0.0, 1e-3])
def test_online_lm_fits_a_batch_from_a_teacher_network(anchor):
    # A batch realisable by the network (a teacher of the same shape): LM drives its error down
    # by orders of magnitude, in residual space (fewer residuals than parameters) and anchored.
    rng = np.random.default_rng(1)
    teacher, student = TanhNARX(4, 3, 2, rng), TanhNARX(4, 3, 2, rng)
    X = rng.normal(size=(8, 4))
    Y, _ = teacher.forward(X)
    start = float(np.mean((student.forward(X)[0] - Y) ** 2))
    mse, mu = lm_iterations(student, X, Y, iterations=50, mu=0.01, anchor=anchor)
    assert mse < 1e-4 * start
    assert np.isclose(mse, np.mean((student.forward(X)[0] - Y) ** 2))
    assert mu > 0


def test_anchor_keeps_the_weights_near_where_they_were():
    rng = np.random.default_rng(2)
    X, Y = rng.normal(size=(5, 4)), rng.normal(size=(5, 2))
    moves = []
    for anchor in (0.0, 10.0):
        net = TanhNARX(4, 3, 2, np.random.default_rng(3))
        before = net.theta.copy()
        lm_iterations(net, X, Y, iterations=20, mu=0.01, anchor=anchor)
        moves.append(np.linalg.norm(net.theta - before))
    assert moves[1] < 0.5 * moves[0]


def _replay(selector: Selector, online: np.ndarray, offline: np.ndarray, target: np.ndarray):
    """Stream two prescribed prediction series through the selector, as MultiNetwork does."""
    picks1, picks2, outputs = [], [], []
    for t in range(len(target)):
        both = np.stack([online[t], offline[t]])
        s1, s2 = selector.choose()
        picks1.append(s1)
        picks2.append(s2)
        outputs.append(selector.combine(both, s1))
        selector.observe(both, target[t])
    return np.array(picks1), np.array(picks2), np.array(outputs)


def test_criterion_1_picks_the_lower_error_network_at_every_step():
    # Two outputs; on the first the online network is always the closer, on the second the
    # offline one, by margins that vary randomly from step to step.
    rng = np.random.default_rng(4)
    T = 300
    target = rng.normal(size=(T, 2))
    small, large = rng.uniform(0.01, 0.1, (T, 2)), rng.uniform(0.2, 1.0, (T, 2))
    sign = rng.choice([-1.0, 1.0], (T, 2))
    online = target + sign * np.stack([small[:, 0], large[:, 1]], axis=1)
    offline = target + sign * np.stack([large[:, 0], small[:, 1]], axis=1)
    picks1, _, outputs = _replay(Selector(np.array([0, 1]), 10, 0.2, 0.8), online, offline, target)
    # the first sample has no error yet: offline by rule; from then on, the lower-error network
    assert (picks1[0] == OFFLINE).all()
    assert (picks1[1:, 0] == ONLINE).all() and (picks1[1:, 1] == OFFLINE).all()
    np.testing.assert_array_equal(outputs[1:, 0], online[1:, 0])
    np.testing.assert_array_equal(outputs[1:, 1], offline[1:, 1])
    assert switching_count(picks1).tolist() == [1, 0]


def test_criterion_1_follows_the_last_error_and_criterion_2_switches_less():
    # The better network alternates at random every few steps: criterion 1 picks, at each step,
    # the network whose last error was smaller; criterion 2 (with its MSE memory) switches less.
    rng = np.random.default_rng(5)
    T = 400
    target = np.zeros((T, 1))
    online_better = np.repeat(rng.random(T // 4) < 0.5, 4)
    errors = np.where(online_better, 0.1, 0.3)
    online = (errors * rng.choice([-1, 1], T))[:, None]
    offline = np.where(online_better, 0.3, 0.1)[:, None] + rng.uniform(0, 0.05, (T, 1))
    picks1, picks2, _ = _replay(Selector(np.array([0]), 50, 0.2, 0.8), online, offline, target)
    last_online = online[:-1, 0] ** 2
    last_offline = offline[:-1, 0] ** 2
    np.testing.assert_array_equal(picks1[1:, 0], (last_online >= last_offline).astype(np.int8))
    assert switching_count(picks2)[0] <= switching_count(picks1)[0]


def test_selection_groups_keep_a_heading_pair_together():
    selector = Selector(np.array([0, 1, 1]), 5, 0.2, 0.8)  # a plain output, then a (sin, cos) pair
    target = np.zeros(3)
    selector.observe(np.array([[0.0, 0.5, 0.0], [1.0, 0.1, 0.1]]), target)  # pair: online 0.125, offline 0.01
    s1, _ = selector.choose()
    assert s1.tolist() == [ONLINE, OFFLINE]
    combined = selector.combine(np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]), s1)
    assert combined.tolist() == [1.0, 5.0, 6.0]


SUBSYSTEMS = {"longitudinal": {"states": ["a"], "controls": ["u1"], "coupling": ["b"]},
              "lateral": {"states": ["b", "psi_deg"], "controls": ["u2"], "coupling": ["a"]}}
OFFLINE_SETTINGS = {"hidden": 4, "lags": 2, "samples": 300, "max_iterations": 30, "error_goal": 1e-9}
ONLINE_SETTINGS = {"hidden": 3, "lags": 2, "batch": 5, "spacing": 2, "iterations": 5, "retrain_threshold": 1e-6,
                   "anchor": 1.0, "predict": "increment"}
SELECTION = {"per": "channel", "mse_window": 20, "w1": 0.2, "w2": 0.8}


def _system(T: int, seed: int):
    """A small coupled system in normalised units: features a, b, psi (sin, cos), u1, u2;
    targets a, b, psi at the next step."""
    rng = np.random.default_rng(seed)
    u = rng.normal(size=(T + 1, 2))
    a, b, psi = np.zeros(T + 1), np.zeros(T + 1), np.zeros(T + 1)
    for t in range(T):
        a[t + 1] = 0.9 * a[t] + 0.3 * np.tanh(u[t, 0]) + 0.05 * b[t]
        b[t + 1] = 0.8 * b[t] + 0.3 * u[t, 1] + 0.05 * a[t]
        psi[t + 1] = 0.95 * psi[t] + 0.1 * b[t]  # stationary: both flights cover the same headings
    features = np.stack([a, b, np.sin(psi), np.cos(psi), u[:, 0], u[:, 1]], axis=1)[:-1]
    targets = np.stack([a, b, np.sin(psi), np.cos(psi)], axis=1)[1:]
    windows = np.stack([features[k - 1:k + 1] for k in range(1, T)])  # 2 rows: lags 2
    return windows, targets[1:]


def _multinet(**overrides):
    windows, targets = _system(400, 0)
    settings = {"feature_names": ["a", "b", "psi_sin", "psi_cos", "u1", "u2"],
                "target_names": ["a", "b", "psi_sin", "psi_cos"], "train_windows": windows,
                "train_targets": targets, "subsystems": SUBSYSTEMS, "offline": OFFLINE_SETTINGS,
                "online": ONLINE_SETTINGS, "selection": SELECTION,
                "current_state": (np.array([0, 1, 2, 3]), np.ones(4), np.zeros(4)), **overrides}
    return MultiNetwork(**settings)


def test_multinetwork_streams_are_consistent_and_the_offline_net_learnt_the_system():
    learner = _multinet()
    assert learner.window == 2 and learner.n_hidden == 6
    assert all(s.offline_fit["mse"] < 1e-3 for s in learner.subsystems)
    windows, targets = _system(300, 1)  # another flight of the same system
    returned = np.stack([learner.update(w, y) for w, y in zip(windows, targets)])
    streams = learner.streams()
    np.testing.assert_array_equal(returned, streams["criterion1"])
    groups = learner.selector.group_of_column
    for criterion in ("1", "2"):
        chosen = streams[f"selection{criterion}"][:, groups]  # (T, targets), 0 online 1 offline
        expected = np.where(chosen == ONLINE, streams["online"], streams["offline"])
        np.testing.assert_array_equal(streams[f"criterion{criterion}"], expected)
    assert learner.group_names == ["a", "b", "psi_deg"]
    offline_mse = np.mean((streams["offline"] - targets) ** 2)
    persistence_mse = np.mean((windows[:, -1, :4] - targets) ** 2)
    assert offline_mse < 0.1 * persistence_mse
    assert streams["retrained"].shape == (len(targets), 2) and streams["retrained"].any()


def test_multinetwork_rejects_subsystems_that_do_not_cover_every_target():
    with pytest.raises(ConfigError, match="missing \\['psi_sin', 'psi_cos'\\]"):
        _multinet(subsystems={"longitudinal": SUBSYSTEMS["longitudinal"],
                              "lateral": {"states": ["b"], "controls": ["u2"]}})
    with pytest.raises(ConfigError, match="channel 'elevator_deg'"):
        _multinet(subsystems={**SUBSYSTEMS, "longitudinal": {"states": ["a"], "controls": ["elevator_deg"]}})


def test_an_offline_fit_too_large_for_levenberg_marquardt_is_a_setting_error():
    with pytest.raises(ConfigError, match="lower learner.offline.samples or learner.offline.hidden"):
        _multinet(offline={**OFFLINE_SETTINGS, "hidden": 1000})


@pytest.mark.parametrize("n_in, hidden, outputs, batch, anchor, goal", [
    (33, 4, 7, 5, 10.0, 1e-3),   # the default longitudinal online network: Woodbury, W₂'s span smaller than O
    (4, 3, 2, 8, 0.1, 0.0),      # more hidden units than outputs: the span is all of the output space
    (4, 3, 2, 30, 1e-3, 0.0)])   # more residuals than weights: the direct (JᵀJ + cI) solve
def test_the_compiled_lm_takes_the_steps_of_the_numpy_reference(n_in, hidden, outputs, batch, anchor, goal):
    rng = np.random.default_rng(30)
    net = TanhNARX(n_in, hidden, outputs, rng)
    net.theta += rng.normal(0, 0.3, net.n_params)
    X, Y = rng.normal(size=(batch, n_in)), rng.normal(size=(batch, outputs))
    twin = TanhNARX(n_in, hidden, outputs, rng)
    twin.theta = net.theta.copy()
    compiled = lm_iterations(net, X, Y, 20, 0.01, anchor=anchor, error_goal=goal)
    reference = reference_lm_iterations(twin, X, Y, 20, 0.01, anchor=anchor, error_goal=goal)
    np.testing.assert_allclose(compiled, reference, rtol=1e-9)
    np.testing.assert_allclose(net.theta, twin.theta, rtol=0, atol=1e-9)
