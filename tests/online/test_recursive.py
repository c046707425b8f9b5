"""Online learners: RLS with a constant trace, RPE-trained MLP/HMLP, RBF, MRAN and EMRAN."""
from __future__ import annotations

import copy

import numpy as np
import pytest

from flexid.online.recursive import (EMRAN, MRAN, ConstantTraceRLS, RecursiveMLP, RecursiveRBF, gaussian,
                                     online_metrics, run_online)


def linear_stream(rng, n, theta, noise=0.0):
    """Regressors (n, 4) plus a constant column, targets regressors @ theta (+ noise)."""
    regressors = np.column_stack([rng.normal(size=(n, theta.shape[0] - 1)), np.ones(n)])
    return regressors, regressors @ theta + noise * rng.normal(size=(n, theta.shape[1]))


def mean_squared(errors):
    return float(np.mean(np.square(errors)))


@pytest.mark.parametrize("noise, tolerance", [(0.0, 1e-9), (0.01, 0.01)])
def test_constant_trace_rls_converges_to_known_coefficients(noise, tolerance):
    rng = np.random.default_rng(0)
    theta = rng.normal(size=(5, 2))
    regressors, targets = linear_stream(rng, 2000, theta, noise)
    # A small trace averages the noise over many samples; the estimate still never freezes.
    rls = ConstantTraceRLS(5, 2, trace=0.05 if noise else None)
    run_online(rls, regressors, targets)
    np.testing.assert_allclose(rls.theta, theta, atol=tolerance)
    assert np.trace(rls.P) == pytest.approx(rls.trace)


def test_a_named_stream_shows_its_progress_and_learns_as_an_unnamed_one(monkeypatch, capsys):
    """The bar is drawn between timed updates: the learner and its predictions are the same."""
    import flexid.progress

    rng = np.random.default_rng(2)
    regressors, targets = linear_stream(rng, 1000, rng.normal(size=(5, 2)), noise=0.01)
    monkeypatch.setenv("FLEXID_PROGRESS", "1")
    monkeypatch.setattr(flexid.progress.tqdm, "update", lambda bar, n=1: updates.append(n), raising=True)
    updates = []
    shown = run_online(ConstantTraceRLS(5, 2), regressors, targets, desc="te1")
    assert "te1" in capsys.readouterr().err and updates == [100] * 10  # one update a second of 100-Hz log
    plain = run_online(ConstantTraceRLS(5, 2), regressors, targets)
    np.testing.assert_array_equal(shown.predictions, plain.predictions)


def test_constant_trace_keeps_tracking_where_plain_rls_freezes():
    rng = np.random.default_rng(1)
    before = rng.normal(size=(5, 1))
    after = before + 1.0
    x1, y1 = linear_stream(rng, 2000, before, noise=0.01)
    x2, y2 = linear_stream(rng, 500, after, noise=0.01)
    regressors, targets = np.vstack([x1, x2]), np.vstack([y1, y2])
    constant = ConstantTraceRLS(5, 1, trace=0.5)
    plain = ConstantTraceRLS(5, 1, trace=0.5, constant_trace=False)
    run_online(constant, regressors, targets)
    run_online(plain, regressors, targets)
    assert np.max(np.abs(constant.theta - after)) < 0.02
    # Plain RLS with forgetting 1 has a gain of ~1/t: 500 new samples after 2000 old ones move
    # it only about a fifth of the way.
    assert np.min(np.abs(plain.theta - after)) > 0.5


def nonlinear_static_stream(rng, n):
    inputs = rng.uniform(-1.5, 1.5, size=(n, 2))
    targets = np.column_stack([np.sin(2 * inputs[:, 0]) * inputs[:, 1],
                               np.tanh(inputs[:, 0] + inputs[:, 1] ** 2) - 0.5])
    return inputs, targets


@pytest.mark.parametrize("hybrid", [False, True])
def test_recursive_mlp_learns_a_nonlinear_map_online(hybrid):
    inputs, targets = nonlinear_static_stream(np.random.default_rng(2), 2000)
    run = run_online(RecursiveMLP(2, 10, 2, hybrid=hybrid, seed=3), inputs, targets)
    errors = targets - run.predictions
    quarter = len(errors) // 4
    assert mean_squared(errors[-quarter:]) < 0.25 * mean_squared(errors[:quarter])
    assert online_metrics(targets[-quarter:], run.predictions[-quarter:])["r2"].min() > 0.95


def test_hybrid_mlp_fits_a_linear_system_better_than_the_plain_mlp():
    rng = np.random.default_rng(4)
    n = 1000
    u = np.repeat(rng.uniform(-1, 1, n // 10), 10)
    y = np.zeros(n + 1)
    for t in range(n):
        y[t + 1] = 0.7 * y[t] + 0.5 * u[t]
    inputs, targets = np.column_stack([y[:-1], u]), y[1:, None]
    errors = {hybrid: targets - run_online(RecursiveMLP(2, 5, 1, hybrid=hybrid, seed=5), inputs,
                                           targets).predictions
              for hybrid in (False, True)}
    # The linear part needs no hidden unit at all: the HMLP's direct weights take it at once.
    assert mean_squared(errors[True][n // 2:]) < 0.2 * mean_squared(errors[False][n // 2:])
    assert mean_squared(errors[True][: n // 4]) < mean_squared(errors[False][: n // 4])


def test_recursive_rbf_learns_its_output_weights():
    rng = np.random.default_rng(6)
    centres = np.array([(a, b) for a in (-1.0, 0.0, 1.0) for b in (-0.5, 0.5)])
    true_weights = rng.normal(size=(6, 1))
    rbf = RecursiveRBF(centres, 0.8, n_outputs=1, trace=70.0)   # noise-free: a fast gain is safe
    inputs = rng.uniform(-1.5, 1.5, size=(1500, 2))
    targets = np.array([np.exp(-np.sum((x - centres) ** 2, axis=1) / 0.64) @ true_weights for x in inputs])
    run_online(rbf, inputs, targets)
    np.testing.assert_allclose(rbf.output_layer.theta[:-1], true_weights, atol=1e-6)
    assert rbf.n_hidden == 6


def region_stream(rng, centre, n):
    """Inputs scattered around ``centre`` (2-D), targets a smooth function of them."""
    inputs = np.asarray(centre) + 0.3 * rng.normal(size=(n, 2))
    return inputs, np.column_stack([np.sin(inputs[:, 0]) + 0.3 * inputs[:, 1], np.cos(inputs[:, 1])])


def test_mran_adds_units_when_the_inputs_jump_to_a_new_region():
    rng = np.random.default_rng(7)
    x1, y1 = region_stream(rng, (0.0, 0.0), 400)
    x2, y2 = region_stream(rng, (5.0, 5.0), 100)
    mran = MRAN(2, 2)
    run = run_online(mran, np.vstack([x1, x2]), np.vstack([y1, y2]))
    assert run.n_hidden[399] >= 1
    # The windowed RMS error (48 samples) needs a few large errors before it passes E2.
    assert run.n_hidden[429] > run.n_hidden[399]
    assert np.min(np.linalg.norm(mran.centres - 5.0, axis=1)) < 2.0   # the old region is 7 away


def test_mran_prunes_a_unit_whose_region_is_never_visited_again():
    rng = np.random.default_rng(8)
    x1, y1 = region_stream(rng, (0.0, 0.0), 150)
    x2, y2 = region_stream(rng, (6.0, 6.0), 150)
    mran = MRAN(2, 2, prune_window=100)
    units_near_origin, n_hidden = [], []
    for x, y in zip(np.vstack([x1, x2]), np.vstack([y1, y2])):
        mran.update(x, y)
        units_near_origin.append(int(np.sum(np.linalg.norm(mran.centres, axis=1) < 2.0)))
        n_hidden.append(mran.n_hidden)
    assert units_near_origin[149] >= 1
    # While it is the only unit it is its own largest contribution. From the first unit added
    # in the new region on, the old ones contribute ~exp(-36/σ²) of the largest: negligible, so
    # the last of them goes after exactly prune_window samples (one already negligible in the
    # old region may go earlier).
    first_new = 150 + int(np.argmax(np.array(n_hidden[150:]) > n_hidden[149]))
    assert units_near_origin[first_new + 100 - 2] >= 1
    assert units_near_origin[first_new + 100 - 1] == 0
    assert len(mran.w) == mran.n_outputs + mran.n_hidden * mran.unit_size
    assert mran.P.shape == (len(mran.w), len(mran.w))


def grown(network_class, rng):
    network = network_class(2, 2)
    for centre in [(0.0, 0.0), (3.0, 0.0), (0.0, 3.0)]:
        run_online(network, *region_stream(rng, centre, 30))
    return network


def unit_parameters(network):
    """(K, n_outputs + n_inputs + 1): each unit's weights, centre and width."""
    return np.column_stack([network.weights, network.centres, network.widths])


def unit_blocks(network, P=None):
    """P's unit part as (K, K, unit_size, unit_size): block [i, j] couples units i and j."""
    P = network.P if P is None else P
    K, size = network.n_hidden, network.unit_size
    return P[network.n_outputs:, network.n_outputs:].reshape(K, size, K, size).transpose(0, 2, 1, 3)


def test_emran_updates_only_the_winner_unit():
    emran = grown(EMRAN, np.random.default_rng(9))
    assert emran.n_hidden >= 3
    emran.e1 = np.inf  # no growth this step: force the EKF branch
    x = emran.centres[1] + 0.05
    winner = int(np.argmin(np.linalg.norm(emran.centres - x, axis=1)))
    units_before, P_before = unit_parameters(emran), emran.P.copy()
    emran.update(x, np.array([2.0, -2.0]))
    others = np.arange(emran.n_hidden) != winner
    np.testing.assert_array_equal(unit_parameters(emran)[others], units_before[others])
    assert not np.allclose(unit_parameters(emran)[winner], units_before[winner])
    untouched = np.ix_(others, others)
    np.testing.assert_array_equal(unit_blocks(emran)[untouched], unit_blocks(emran, P_before)[untouched])


def test_mran_updates_every_unit_the_input_reaches():
    mran = grown(MRAN, np.random.default_rng(9))
    mran.e1 = np.inf
    mran.active_threshold = 0.0   # the step on every unit (by default, on those with φ >= 0.01)
    x = mran.centres[1] + 0.05
    phi = gaussian(x, mran.centres, mran.widths)
    units_before = unit_parameters(mran)
    mran.update(x, np.array([2.0, -2.0]))
    changed = np.any(unit_parameters(mran) != units_before, axis=1)
    assert np.sum(phi > 1e-8) >= 3 and changed[phi > 1e-8].all()
    # A unit whose activation underflows to 0 has a zero gradient: with P block-diagonal nothing
    # couples it to the others (the full EKF would move it through its cross-covariances).
    assert not changed[phi == 0.0].any()


def test_run_online_records_each_prediction_before_learning():
    inputs, targets = nonlinear_static_stream(np.random.default_rng(10), 50)
    run = run_online(RecursiveMLP(2, 4, 2, seed=11), inputs, targets)
    twin = RecursiveMLP(2, 4, 2, seed=11)
    for x, y, recorded in zip(inputs, targets, run.predictions):
        np.testing.assert_allclose(recorded, twin.predict(x), rtol=0, atol=1e-12)
        twin.update(x, y)
    assert run.predictions.shape == targets.shape
    assert run.step_seconds.shape == run.n_hidden.shape == (50,)
    assert np.all(run.step_seconds > 0) and np.all(run.n_hidden == 4)


def test_online_metrics_definitions():
    targets = np.array([[1.0, 2.0], [-1.0, 4.0], [1.0, 0.0], [-1.0, 2.0]])
    perfect = online_metrics(targets, targets)
    np.testing.assert_allclose(perfect["rmse"], 0.0)
    np.testing.assert_allclose(perfect["r2"], 1.0)
    silent = online_metrics(targets, np.zeros_like(targets))
    np.testing.assert_allclose(silent["pct_rmse"], 100.0)   # predicting 0 is 100 % of the RMS
    np.testing.assert_allclose(silent["rmse"], [1.0, np.sqrt(6.0)])
    np.testing.assert_allclose(silent["r2"], [1.0 - 4.0 / 4.0, 1.0 - 24.0 / 8.0])
    assert silent["pct_rmse_mean"] == pytest.approx(100.0)


def test_emran_keeps_its_covariance_block_diagonal_and_positive_definite():
    emran = grown(EMRAN, np.random.default_rng(12))
    run_online(emran, *region_stream(np.random.default_rng(13), (1.5, 1.5), 200))
    assert np.all(unit_blocks(emran)[~np.eye(emran.n_hidden, dtype=bool)] == 0.0)
    assert np.all(emran.P[:emran.n_outputs, emran.n_outputs:] == 0.0)
    assert np.linalg.eigvalsh(emran.P).min() > 0.0


def finite_difference_jacobian(predict, parameters, x, step=1e-6):
    """∂predict(x)/∂parameters by central differences, (n_params, n_outputs)."""
    rows = []
    for i in range(parameters.size):
        original = parameters[i]
        parameters[i] = original + step
        up = predict(x)
        parameters[i] = original - step
        down = predict(x)
        parameters[i] = original
        rows.append((up - down) / (2 * step))
    return np.array(rows)


@pytest.mark.parametrize("hybrid", [False, True])
def test_mlp_gradient_matches_finite_differences(hybrid):
    rng = np.random.default_rng(14)
    mlp = RecursiveMLP(3, 4, 2, hybrid=hybrid, seed=15)
    mlp.W2[:] = rng.normal(size=mlp.W2.shape)   # make every hidden unit matter
    x = rng.normal(size=3)
    analytic = mlp._gradient(x, np.tanh(mlp.W1 @ x + mlp.b1))
    np.testing.assert_allclose(analytic, finite_difference_jacobian(mlp.predict, mlp.theta, x), atol=1e-8)


def test_mran_gradient_matches_finite_differences():
    mran = grown(MRAN, np.random.default_rng(16))
    x = mran.centres[0] + 0.4
    offsets = x - mran.centres
    squared_distances = np.sum(offsets**2, axis=1)
    phi = np.exp(-squared_distances / mran.widths**2)
    analytic = mran._gradient(np.arange(mran.n_hidden), phi, offsets, squared_distances)
    np.testing.assert_allclose(analytic, finite_difference_jacobian(mran.predict, mran.w, x), atol=1e-8)


@pytest.mark.parametrize("make", [
    lambda: ConstantTraceRLS(3, 2), lambda: RecursiveMLP(3, 4, 2), lambda: RecursiveMLP(3, 4, 2, hybrid=True),
    lambda: RecursiveRBF(np.random.default_rng(0).normal(size=(5, 3)), width=1.5, n_outputs=2),
    lambda: MRAN(3, 2), lambda: EMRAN(3, 2)], ids=["rls", "mlp", "hmlp", "rbf", "mran", "emran"])
def test_a_deep_copy_learns_exactly_like_the_original(make):
    # flexid-online copies one prototype learner per sortie: the copy must be a working learner.
    rng = np.random.default_rng(1)
    x = rng.normal(size=(200, 3))
    y = np.column_stack([np.tanh(x[:, 0] + x[:, 1]), x[:, 2] * x[:, 0]])
    original, copied = make(), copy.deepcopy(make())
    np.testing.assert_array_equal(run_online(copied, x, y).predictions, run_online(original, x, y).predictions)


# ---- the update rules against their textbook forms; bounded growth; learning a known system ----

def reference_ekf_step(w, P, a, error, r, q):
    """The textbook EKF on the whole parameter vector: K = Pa (R + aᵀPa)⁻¹, w + Ke, P - KaᵀP + qI."""
    gain = P @ a @ np.linalg.inv(r * np.eye(a.shape[1]) + a.T @ P @ a)
    return w + gain @ error, P - gain @ a.T @ P + q * np.eye(len(P))


def ekf_inputs(network, x):
    offsets = x - network.centres
    squared_distances = np.sum(offsets**2, axis=1)
    return np.exp(-squared_distances / network.widths**2), offsets, squared_distances


def block_rows(network, units):
    """w's rows of the bias and of ``units``."""
    return np.concatenate([np.arange(network.n_outputs), network.n_outputs + (
        np.asarray(units)[:, None] * network.unit_size + np.arange(network.unit_size)).ravel()])


def block_diag_mask(network):
    """Where P's block-diagonal part (bias, then unit by unit) lies, (len(w), len(w))."""
    group = np.concatenate([np.zeros(network.n_outputs, int),
                            1 + np.repeat(np.arange(network.n_hidden), network.unit_size)])
    return group[:, None] == group[None, :]


def test_block_diagonal_mran_step_equals_the_full_ekf_when_the_cross_covariances_are_zero():
    # Every unit updated (active_threshold 0), no growth or pruning this step: the block update
    # must give the full EKF's parameters and its diagonal blocks of P, and only drop the cross
    # terms the full step creates.
    mran = MRAN(2, 2, active_threshold=0.0, prune_window=10**6)
    for centre in [(0.0, 0.0), (3.0, 0.0), (0.0, 3.0), (1.5, 1.5)]:
        run_online(mran, *region_stream(np.random.default_rng(20), centre, 30))
    assert mran.n_hidden >= 3
    mran.e1 = np.inf
    x, y = np.array([1.2, 1.4]), np.array([2.0, -1.0])
    phi, offsets, squared_distances = ekf_inputs(mran, x)
    a = mran._gradient(np.arange(mran.n_hidden), phi, offsets, squared_distances)
    w_full, P_full = reference_ekf_step(mran.w.copy(), mran.P, a, y - mran.predict(x), mran.r, mran.q)
    mran.update(x, y)
    np.testing.assert_allclose(mran.w, w_full, rtol=0, atol=1e-12)
    blocks = block_diag_mask(mran)
    np.testing.assert_allclose(mran.P[blocks], P_full[blocks], rtol=0, atol=1e-12)
    assert np.abs(P_full[~blocks]).max() > 1e-4   # what the decoupled EKF leaves out is not nothing


def test_emran_step_equals_the_full_ekf_on_the_bias_and_the_winner():
    emran = grown(EMRAN, np.random.default_rng(21))
    emran.e1, emran.prune_window = np.inf, 10**6
    x, y = emran.centres[2] + 0.1, np.array([1.0, 0.5])
    phi, offsets, squared_distances = ekf_inputs(emran, x)
    winner = int(np.argmin(squared_distances))
    rows = block_rows(emran, [winner])
    a = emran._gradient(np.array([winner]), phi, offsets, squared_distances)
    w_full, P_full = reference_ekf_step(emran.w[rows].copy(), emran.P[np.ix_(rows, rows)], a,
                                        y - emran.predict(x), emran.r, emran.q)
    emran.update(x, y)
    np.testing.assert_allclose(emran.w[rows], w_full, rtol=0, atol=1e-12)
    n = emran.n_outputs
    np.testing.assert_allclose(emran.P[np.ix_(rows[:n], rows[:n])], P_full[:n, :n], rtol=0, atol=1e-12)
    np.testing.assert_allclose(emran.P[np.ix_(rows[n:], rows[n:])], P_full[n:, n:], rtol=0, atol=1e-12)


def test_localised_mran_leaves_an_inactive_unit_alone_but_owes_it_q_every_step():
    mran = MRAN(2, 2, active_threshold=0.01, prune_window=10**6)
    run_online(mran, *region_stream(np.random.default_rng(22), (0.0, 0.0), 60))
    mran._add_unit(weight=np.array([1.0, 1.0]), centre=np.array([9.0, 9.0]), width=1.0)   # far away
    far = mran.n_hidden - 1
    mran.e1 = np.inf
    before, P_before = unit_parameters(mran)[far].copy(), unit_blocks(mran)[far, far].copy()
    inputs, targets = region_stream(np.random.default_rng(23), (0.0, 0.0), 25)
    run_online(mran, inputs, targets)                          # φ_far ~ exp(-160): inactive throughout
    np.testing.assert_array_equal(unit_parameters(mran)[far], before)
    np.testing.assert_allclose(unit_blocks(mran)[far, far], P_before + 25 * mran.q * np.eye(mran.unit_size),
                               rtol=0, atol=1e-12)
    # Once active, its step starts from that owed covariance: the full EKF on the same P agrees.
    x, y = np.array([8.6, 9.2]), np.array([0.3, -0.2])
    phi, offsets, squared_distances = ekf_inputs(mran, x)
    active = np.flatnonzero(phi >= mran.active_threshold)
    assert far in active
    rows = block_rows(mran, active)
    a = mran._gradient(active, phi, offsets, squared_distances)
    w_full, _ = reference_ekf_step(mran.w[rows].copy(), mran.P[np.ix_(rows, rows)], a, y - mran.predict(x),
                                   mran.r, mran.q)
    mran.update(x, y)
    np.testing.assert_allclose(mran.w[rows], w_full, rtol=0, atol=1e-12)


@pytest.mark.parametrize("network_class", [MRAN, EMRAN])
def test_the_unit_count_never_passes_max_units(network_class):
    # Novel inputs with large errors all the time: growth is limited by the cap alone, after
    # which the sample goes to the EKF.
    rng = np.random.default_rng(24)
    network = network_class(3, 2, max_units=6)
    run = run_online(network, rng.uniform(-20, 20, size=(300, 3)), rng.normal(0, 5, size=(300, 2)))
    assert run.n_hidden.max() == 6
    assert network.ekf_steps > 0 and len(network.w) == network.n_outputs + network.n_hidden * network.unit_size


RBF_CENTRES = np.array([[-1.0, -0.5], [0.8, 0.6], [0.0, 1.2]])
RBF_WIDTHS = np.array([0.9, 0.7, 1.1])
RBF_WEIGHTS = np.array([[1.0, -0.5], [-0.8, 0.9], [0.6, 0.4]])


def rbf_system(X):
    """A known Gaussian RBF network: bias 0.2, three units, two outputs (target spread 0.29 RMS)."""
    return 0.2 + np.exp(-np.sum((X[:, None, :] - RBF_CENTRES) ** 2, axis=-1) / RBF_WIDTHS**2) @ RBF_WEIGHTS


@pytest.mark.parametrize("network_class", [MRAN, EMRAN])
def test_mran_learns_a_known_rbf_system(network_class):
    # Thresholds for this system's scale (targets 0.29 RMS about their mean, noise 0.01): after
    # 4000 noisy samples the network reproduces the noise-free map on fresh inputs to 0.02 RMS,
    # 7 % of the spread, with a handful of units.
    rng = np.random.default_rng(25)
    inputs = rng.uniform(-2, 2, size=(4000, 2))
    network = network_class(2, 2, e1=0.05, e2=0.03)
    run = run_online(network, inputs, rbf_system(inputs) + 0.01 * rng.normal(size=(4000, 2)))
    fresh = rng.uniform(-2, 2, size=(2000, 2))
    error = np.array([network.predict(x) for x in fresh]) - rbf_system(fresh)
    assert np.sqrt(np.mean(error**2)) < 0.02
    assert 3 <= run.n_hidden[-1] <= network.max_units


def reference_rpe_update(mlp, x, y):
    """The recursive prediction error step as written in the module docstring, with the dense ψ."""
    h, y_hat = mlp._forward(x)
    psi = mlp._gradient(x, h)
    P_psi = mlp.P @ psi
    gain = np.linalg.solve(psi.T @ P_psi + mlp.forgetting * np.eye(len(y)), P_psi.T).T
    mlp.theta += gain @ (y - y_hat)
    P = (mlp.P - gain @ P_psi.T) / mlp.forgetting
    mlp.P = 0.5 * (P + P.T) * (mlp.trace / np.trace(P))
    return y_hat


@pytest.mark.parametrize("hybrid", [False, True])
def test_recursive_mlp_update_equals_the_textbook_rpe_step(hybrid):
    inputs, targets = nonlinear_static_stream(np.random.default_rng(26), 300)
    mlp = RecursiveMLP(2, 5, 2, hybrid=hybrid, forgetting=0.99, seed=27)
    twin = copy.deepcopy(mlp)
    for x, y in zip(inputs, targets):
        np.testing.assert_allclose(mlp.update(x, y), reference_rpe_update(twin, x, y), rtol=0, atol=1e-10)
    np.testing.assert_allclose(mlp.theta, twin.theta, rtol=0, atol=1e-10)
    np.testing.assert_allclose(mlp.P, twin.P, rtol=0, atol=1e-10)
    assert np.trace(mlp.P) == pytest.approx(mlp.trace)


def test_run_online_records_wall_and_cpu_time():
    inputs, targets = nonlinear_static_stream(np.random.default_rng(28), 20)
    run = run_online(ConstantTraceRLS(2, 2), inputs, targets)
    assert run.step_cpu_seconds.shape == run.step_seconds.shape == (20,)
    assert np.all(run.step_cpu_seconds >= 0)
