"""The ceiling estimator of benchmarks/grasp_ceiling.py: densities, SNIS and fixed points.

Everything here is checked against closed forms or quadrature; no attempt is simulated.
"""

import numpy as np
import pytest
from scipy.optimize import brentq

from benchmarks import grasp_ceiling as gc
from envs import grasp_model as gm

LOG_U = gc._LOG_U_POS + gc._LOG_U_REST


def test_component_densities_integrate_to_one():
    a = np.linspace(-np.pi, np.pi, 20001)[:-1]
    for mu, sd in ((0.0, 0.4), (np.pi, 0.4), (1.0, 1.0)):
        assert abs(np.sum(np.exp(gc._log_wrapped_normal(a, mu, sd))) * (a[1] - a[0]) - 1) < 1e-6
    g = np.linspace(0.0, 1.0, 1001)
    mid = (g[1:] + g[:-1]) / 2
    p = np.stack(np.meshgrid(mid, mid, indexing="ij"), -1).reshape(-1, 2)
    lp = gc._log_gauss_box(p, np.array([0.2, 0.9]), np.array([0.1, 0.3]), np.zeros(2), np.ones(2))
    assert abs(np.sum(np.exp(lp)) * 1e-6 - 1) < 1e-4
    assert np.isneginf(gc._log_gauss_box(np.array([[1.5, 0.5]]), np.zeros(2), np.ones(2), np.zeros(2), np.ones(2)))


def _fake_policy():
    """A 'policy' with a known density: TCP N(brick, 1 cm) in the box, the rest uniform."""
    mu, sd = gm.BRICK_CENTRE, np.full(3, 0.01)
    low, high = gc._LOW[:3], gc._HIGH[:3]

    def sample(n, seed):
        rng = np.random.default_rng(seed + 100)
        return np.concatenate([gc._sample_gauss_box(rng, n, mu, sd, low, high),
                               rng.uniform(gc._LOW[3:], gc._HIGH[3:], size=(n, 4))], axis=1)

    return sample, lambda x: gc._log_gauss_box(np.asarray(x, np.float64)[:, :3], mu, sd, low, high) + gc._LOG_U_REST


@pytest.mark.parametrize("with_policy", [False, True])
def test_mixture_density_is_normalised(with_policy):
    """E_g[u / g] = 1 for the uniform density u: fails if any component's normaliser is off."""
    sample, log_prob = _fake_policy() if with_policy else (None, None)
    prop = gc.Proposal(policy_sample=sample, policy_log_prob=log_prob)
    x, comp = prop.sample(np.random.default_rng(1), 100_000)
    assert x.dtype == np.float32 and np.all((x >= gm.GRASP7_LOW) & (x <= gm.GRASP7_HIGH))
    assert len(np.unique(comp)) == (4 if with_policy else 3)
    w = np.exp(LOG_U - prop.log_prob(x))
    assert abs(w.mean() - 1) < 4 * w.std() / np.sqrt(len(w)) + 1e-3
    # and E_g[h / g] = 1 for the near component's own density h (its support is not the box)
    near = prop._component_log_probs(x.astype(np.float64))[2]
    w = np.exp(near - prop.log_prob(x))
    assert abs(w.mean() - 1) < 4 * w.std() / np.sqrt(len(w))
    with pytest.raises(ValueError):
        gc.Proposal(weights=(-1, 1, 1))


def test_snis_against_closed_form():
    """1-D: x ~ g = Beta(0.5, 1) on (0, 1), S = x < 0.1, r = a S: c(T) = p e^{a/T} / (p e^{a/T} + 1 − p)."""
    rng = np.random.default_rng(0)
    x = rng.beta(0.5, 1.0, size=200_000)
    log_g = np.log(0.5) - 0.5 * np.log(x)
    s = x < 0.1
    for a, t in ((3.0, 1.0), (3.0, 0.5), (6.0, 1.5)):
        e = gc.tempered_success(a * s, log_g, s, t)
        want = 0.1 * np.exp(a / t) / (0.1 * np.exp(a / t) + 0.9)
        assert abs(e.success - want) < 4 * e.se, (a, t, e, want)
        assert abs(e.reward_std - a * np.sqrt(want * (1 - want))) < 0.02
        assert 0 < e.ess <= len(x)
    with pytest.raises(ValueError, match="temperature"):
        gc.tempered_success(s * 1.0, log_g, s, 0.0)


def test_scaled_fixed_points_against_closed_form():
    """r = B S with P_g(S) = p exactly (g uniform): T solves T = α max(B sqrt(c(T)(1 − c(T))), 1)."""
    n, p, big_b, alpha = 10_000, 0.01, 12.0, 0.5
    s = np.arange(n) < int(p * n)
    log_g = np.zeros(n)

    def c(t):
        return p * np.exp(big_b / t) / (p * np.exp(big_b / t) + 1 - p)

    def h(t):
        return alpha * max(big_b * np.sqrt(c(t) * (1 - c(t))), 1.0) - t

    points = gc.scaled_fixed_points(big_b * s, log_g, s, alpha)
    grid = np.geomspace(0.05, 50.0, 400)
    vals = np.array([h(t) for t in grid])
    want = [brentq(h, grid[i], grid[i + 1]) for i in np.nonzero((vals[:-1] > 0) & (vals[1:] <= 0))[0]]
    assert len(points) == len(want) >= 1
    for (t, e), t_want in zip(points, want):
        assert abs(t - t_want) < 1e-6 * t_want
        assert abs(e.success - c(t_want)) < 1e-9
    # the bound of the module docstring: the scaled bonus B / (α s) stays below 1 / (α sqrt(c (1 − c)))
    for t, e in points:
        assert big_b / t <= 1 / (alpha * np.sqrt(e.success * (1 - e.success))) + 1e-9


def test_exact_shaping_tcp_sampler_matches_importance_sampling():
    """Moments of the exact TCP draws of exp(−(d − l)² / (2 v)) on the box against SNIS from the uniform."""
    rng = np.random.default_rng(3)
    l, v = 0.009, 2.5e-5
    tcp = gc._sample_shaping_tcp(rng, 20_000, l, v)
    assert np.all((tcp >= gc._LOW[:3]) & (tcp <= gc._HIGH[:3]))
    c = gm.BRICK_CENTRE
    lo, hi = c - 0.05, np.minimum(c + 0.05, gc._HIGH[:3])
    lo = np.maximum(lo, gc._LOW[:3])
    u = rng.uniform(lo, hi, size=(500_000, 3))  # the density is negligible beyond 5 cm (10 sigma)
    du = np.linalg.norm(u - c, axis=1)
    w = np.exp(-(du - l) ** 2 / (2 * v))
    w /= w.sum()
    d = np.linalg.norm(tcp - c, axis=1)
    for f, fu in ((d, du), (tcp[:, 2], u[:, 2])):
        assert abs(f.mean() - np.sum(w * fu)) < 4 * f.std() / np.sqrt(len(f)) + 2e-5


def test_cli_rejects_bad_numbers(capsys):
    assert gc.main(["--temperatures=a,b", "--load=none.npz"]) == 2
    assert "temperatures" in capsys.readouterr().err
    assert gc.main(["--alphas=-1", "--load=none.npz"]) == 2


CASES = np.array([[0.6, 0.0, 0.009, 0.0, 0.0, 0.0, 0.005],       # success
                  [0.6, 0.0, 0.009, 0.0, 0.0, np.pi / 2, 0.02],  # success across the long side
                  [0.6, 0.0, 0.009, 0.0, 0.0, 0.0, 0.02],        # gap wider than the brick: no contact
                  [0.6, 0.04, 0.009, 0.0, 0.0, 0.0, 0.005],      # right finger inside the brick
                  [0.6, 0.0, 0.02, 0.0, np.pi, 0.0, 0.005]],     # fingers up: the palm in the floor
                 np.float32)


def test_simulate_and_reward_of_equal_the_full_rollout():
    """Skipping the penetrating starts changes nothing: outcomes and shaped rewards as the rollout's."""
    from envs.grasp_reference import ReferenceRunner

    fields = dict(success_low=1e-4, reward_l=0.009, reward_v=2.5e-5, reward_tilt=2.0, reward_penetration=3.0,
                  reward_contact=1.0, reward_lift=2.0)
    out = gc.simulate(CASES)
    with ReferenceRunner(gm.GraspConfig(**fields)) as runner:
        reward, success, info = runner(CASES)
    np.testing.assert_array_equal(out["success"], success)
    np.testing.assert_array_equal(out["start_penetration"], [False, False, False, True, True])
    for k in ("contact_left", "contact_right", "lift"):
        np.testing.assert_allclose(out[k], info[k], atol=1e-9)  # parked starts: lift 0 against 2e-13
    np.testing.assert_allclose(gc.reward_of(CASES, out, **fields), reward, atol=1e-9)


def test_classify_hand_cases():
    cls, (_, success, _) = gc.classify(CASES)
    names = [gc.OUTCOMES[c] for c in cls]
    assert names == ["success", "success", "no_contact_at_close", "start_penetration", "start_penetration"]
    np.testing.assert_array_equal(success, [True, True, False, False, False])
    np.testing.assert_allclose(gc.tilt_degrees(CASES), [0, 0, 0, 0, 180], atol=1e-4)
