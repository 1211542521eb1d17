"""Tests of calib.optim.lm (the one Levenberg-Marquardt loop) and calib.optim.robust."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares

from calib.optim import robust
from calib.optim.lm import LMOptions, LMStatus, levenberg_marquardt, minimise
from calib.optim.robust import Loss

T = np.linspace(0.0, 2.0, 15)


def _exp_problems(seed: int, B: int):
    """B curve fits y = a exp(b t) + noise with their own (a, b)."""
    rng = np.random.default_rng(seed)
    truth = np.column_stack([rng.uniform(0.5, 2.0, B), rng.uniform(-1.0, 1.0, B)])
    y = truth[:, :1] * np.exp(truth[:, 1:] * T) + rng.normal(0, 0.05, (B, len(T)))
    x0 = truth * rng.uniform(0.6, 1.4, truth.shape)
    return y, x0


class _ExpStepper:
    """Batched stepper of the curve fits: x (B, 2), residuals (B, m), Marquardt damping."""

    def __init__(self, y):
        self.y = y
        self.n_linearise = 0

    def residuals(self, x):
        return x[:, :1] * np.exp(x[:, 1:] * T) - self.y

    def linearise(self, x, which):
        self.n_linearise += int(which.sum())
        e = np.exp(x[:, 1:] * T)
        J = np.stack([e, x[:, :1] * T * e], axis=2)  # (B, m, 2)
        r = self.residuals(x)
        self.H = np.einsum("bmi,bmj->bij", J, J)
        self.g = np.einsum("bmi,bm->bi", J, r)
        return np.zeros(len(x), bool)

    def step(self, x, lam, which):
        D = np.einsum("bii->bi", self.H)
        A = self.H + lam[:, None, None] * D[:, :, None] * np.eye(2)
        d = -np.linalg.solve(A, self.g[..., None])[..., 0]
        decrease = -np.einsum("bi,bi->b", self.g, d) - 0.5 * np.einsum("bi,bij,bj->b", d, self.H, d)
        return x + d, decrease

    def cost(self, x, which):
        return 0.5 * np.sum(self.residuals(x) ** 2, axis=1)


def test_batched_core_reaches_scipy_least_squares_optimum():
    # seed 0, 12 independent problems in one batch, each against scipy's own LM
    y, x0 = _exp_problems(0, 12)
    stepper = _ExpStepper(y)
    res = minimise(stepper, x0, LMOptions(max_iterations=100, ftol=1e-15, xtol=1e-15), n_problems=12)
    assert all(LMStatus(s).success for s in res.status)
    for b in range(12):
        ref = least_squares(lambda p: p[0] * np.exp(p[1] * T) - y[b], x0[b], method="lm", xtol=1e-15, ftol=1e-15)
        np.testing.assert_allclose(res.x[b], ref.x, rtol=1e-7)
        assert res.cost[b] == pytest.approx(ref.cost, rel=1e-10)
    hist = np.array(res.history)
    assert hist.shape[1] == 12 and np.all(np.diff(hist, axis=0) <= 0)


def test_batched_core_leaves_inactive_problems_alone():
    y, x0 = _exp_problems(1, 5)
    active = np.array([True, False, True, True, False])
    res = minimise(_ExpStepper(y), x0, LMOptions(), n_problems=5, active=active)
    np.testing.assert_array_equal(res.x[~active], x0[~active])
    assert np.all(res.status[~active] == LMStatus.INACTIVE) and np.all(res.iterations[~active] == 0)
    assert np.all(res.iterations[active] > 0)


class _ScriptedStepper:
    """B = 1 stepper with prescribed costs: records the damping of every step."""

    def __init__(self, costs, decreases):
        self.costs, self.decreases = list(costs), list(decreases)
        self.lams = []
        self.k = 0

    def linearise(self, x, which):
        return np.zeros(1, bool)

    def step(self, x, lam, which):
        self.lams.append(float(lam[0]))
        d = self.decreases[self.k]
        return x + 1, np.array([d])

    def cost(self, x, which):
        if x == 0:
            return np.array([self.costs[0]])
        self.k += 1
        return np.array([self.costs[self.k]])


def test_nielsen_damping_rule():
    # initial cost 10; step 1 rejected (cost up), step 2 rejected, step 3 accepted with gain 1,
    # step 4 accepted with gain 0.5, step 5 accepted with gain 0.9
    costs = [10.0, 11.0, 12.0, 8.0, 7.0, 6.1]
    decreases = [1.0, 1.0, 2.0, 2.0, 1.0]
    st = _ScriptedStepper(costs, [np.nan] + decreases)

    def step(x, lam, which):  # the decrease of trial k is decreases[k]
        st.lams.append(float(lam[0]))
        return x + 1, np.array([decreases[len(st.lams) - 1]])

    st.step = step
    res = minimise(st, 0, LMOptions(max_iterations=3, lambda_initial=1.0, ftol=0.0, xtol=0.0))
    lam0 = 1.0
    expected = [lam0, lam0 * 2, lam0 * 2 * 4]  # rejections: lambda *= nu, nu *= 2
    lam = expected[-1] * max(1 / 3, 1 - (2 * 1.0 - 1) ** 3)  # accepted, gain 1: lambda / 3, nu = 2
    expected.append(lam)
    lam *= max(1 / 3, 1 - (2 * 0.5 - 1) ** 3)  # gain 0.5: lambda unchanged
    expected.append(lam)
    np.testing.assert_allclose(st.lams, expected)
    assert res.iterations[0] == 3 and res.status[0] == LMStatus.MAX_ITERATIONS
    assert [h[0] for h in res.history] == [10.0, 8.0, 7.0, 6.1]


def test_rejections_until_lambda_max_stop_with_no_decrease():
    class Stuck:
        def linearise(self, x, which):
            return np.zeros(1, bool)

        def step(self, x, lam, which):
            return x + 1.0, np.array([1.0])

        def cost(self, x, which):
            return np.array([1.0 + x])  # every step increases the cost

    res = minimise(Stuck(), 0.0, LMOptions(lambda_initial=1e-3, lambda_max=1e16))
    assert res.status[0] == LMStatus.NO_DECREASE and LMStatus.NO_DECREASE.success
    assert res.x == 0.0 and res.iterations[0] == 0 and len(res.history) == 1


class _Script:
    """B = 1 stepper whose step k has model decrease decreases[k] and leads to cost costs[k + 1]."""

    def __init__(self, costs, decreases):
        self.costs, self.decreases, self.n_cost, self.n_step = costs, decreases, 0, 0

    def linearise(self, x, which):
        return np.zeros(1, bool)

    def step(self, x, lam, which):
        self.n_step += 1
        return self.n_step, np.array([self.decreases[self.n_step - 1]])

    def cost(self, x, which):
        self.n_cost += 1
        return np.array([self.costs[x]])


def test_a_fresh_linearisation_that_models_no_decrease_converges():
    # step 1 (fresh) decreases 10 -> 5; step 2 (fresh) models 1e-14 <= ftol * 5: converged without
    # evaluating its cost
    st = _Script([10.0, 5.0, 4.999], [6.0, 1e-14])
    res = minimise(st, 0, LMOptions(ftol=1e-12, xtol=0.0))
    assert res.status[0] == LMStatus.CONVERGED and res.iterations[0] == 1 and res.x == 1
    assert st.n_step == 2 and st.n_cost == 2  # x0 and step 1 only
    # the same small model decrease after a rejection (not a fresh linearisation) does not stop:
    # step 1 rejected (cost up), step 2 (same linearisation, more damping) models 1e-14 and is
    # tried, step 3 after its acceptance models 1e-14 again and stops
    st = _Script([10.0, 11.0, 9.0, 8.0], [1.0, 1e-14, 1e-14])
    res = minimise(st, 0, LMOptions(ftol=1e-12, xtol=0.0))
    assert st.n_step == 3 and st.n_cost == 3 and res.x == 2 and res.status[0] == LMStatus.CONVERGED


def _curve(x):
    return x[0] * np.exp(x[1] * T) + x[2]


def _fun_jac_for(y):
    def fun(x):
        return _curve(x) - y

    def fun_jac(x):
        e = np.exp(x[1] * T)
        return fun(x), np.column_stack([e, x[0] * T * e, np.ones_like(T)])

    return fun, fun_jac


@pytest.mark.parametrize("loss", [Loss.LINEAR, Loss.HUBER, Loss.CAUCHY])
def test_dense_adapter_matches_scipy_least_squares(loss):
    # seed 3; two gross outliers for the robust losses (IRLS reaches scipy's robust optimum)
    rng = np.random.default_rng(3)
    y = _curve(np.array([1.5, -0.7, 0.3])) + rng.normal(0, 0.02, len(T))
    y[[4, 9]] += [0.8, -0.6]
    fun, fun_jac = _fun_jac_for(y)
    x0 = np.array([1.0, -0.3, 0.0])
    seen = []
    res = levenberg_marquardt(fun, fun_jac, x0, loss=loss.value, loss_scale=0.05, max_iterations=200, ftol=1e-15,
                              callback=lambda i, c: seen.append((i, c)))
    ref = least_squares(fun, x0, jac=lambda x: fun_jac(x)[1], loss=loss.value, f_scale=0.05, method="trf",
                        xtol=1e-15, ftol=1e-15, gtol=1e-15)
    assert res.success, res.message
    np.testing.assert_allclose(res.x, ref.x, rtol=1e-6, atol=1e-9)
    assert res.cost == pytest.approx(ref.cost, rel=1e-9)
    # the result's fields: residuals unweighted, jac = sqrt(w) J, history of accepted iterations
    r, J = fun_jac(res.x)
    np.testing.assert_allclose(res.residuals, r)
    w = robust.weights(np.abs(r), loss, 0.05)
    np.testing.assert_allclose(res.jac, J * np.sqrt(w)[:, None])
    assert len(res.history) == res.iterations + 1 and np.all(np.diff(res.history) <= 0)
    assert [i for i, _ in seen] == list(range(1, res.iterations + 1))
    assert [c for _, c in seen] == res.history[1:]


def test_dense_adapter_reports_max_iterations():
    fun, fun_jac = _fun_jac_for(_curve(np.array([1.5, -0.7, 0.3])))
    res = levenberg_marquardt(fun, fun_jac, np.array([1.0, -0.3, 0.0]), max_iterations=2)
    assert not res.success and res.iterations == 2 and res.message == "maximum number of iterations reached"
    np.testing.assert_allclose(res.jac, fun_jac(res.x)[1])


@pytest.mark.parametrize("loss", [Loss.LINEAR, Loss.HUBER, Loss.CAUCHY])
def test_robust_cost_and_weights_follow_scipy_rho(loss):
    # scipy's cost at any point of a robust least_squares run is 1/2 sum s^2 rho(f^2 / s^2)
    rng = np.random.default_rng(4)
    f = rng.normal(0, 3.0, 40)
    s = 1.7
    ref = least_squares(lambda x: f + 0 * x, np.zeros(1), loss=loss.value, f_scale=s, max_nfev=1)
    assert robust.cost(np.abs(f), loss, s) == pytest.approx(ref.cost, rel=1e-12)
    # weight = rho'(z) at z = (r / s)^2, by central differences of rho
    z = (f / s) ** 2
    h = 1e-6 * np.maximum(z, 1e-3)
    drho = (robust.rho(z + h, loss) - robust.rho(z - h, loss)) / (2 * h)
    np.testing.assert_allclose(robust.weights(np.abs(f), loss, s), drho, rtol=1e-6)
    # GTSAM's mEstimator form of the same loss (threshold k = s): Huber 1/2 r^2 | k r - k^2 / 2
    r = np.abs(f)
    if loss is Loss.HUBER:
        np.testing.assert_allclose(robust.cost_terms(r, loss, s), np.where(r <= s, 0.5 * r**2, s * r - 0.5 * s**2),
                                   rtol=1e-12)
    if loss is Loss.LINEAR:
        np.testing.assert_array_equal(robust.cost_terms(r, loss, s), 0.5 * r**2)


def test_loss_names():
    assert robust.as_loss("none") is Loss.LINEAR and robust.as_loss("cauchy") is Loss.CAUCHY
    with pytest.raises(ValueError, match="unknown robust loss"):
        robust.as_loss("tukey")
    from calib import calibrate

    assert calibrate.Loss is Loss
