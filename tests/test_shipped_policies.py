"""The grasp policies shipped in models/ reload on a CPU and their top samples grasp.

Each folder in models/ is a run directory (config.json + checkpoints/) written by
experiments/train.py. The test reloads it with orbax exactly as experiments/sample.py
does, draws policy samples, ranks them by the surrogate (the thesis's ranking, §6.4)
and re-simulates the top ones in plain MuJoCo on the CPU (envs.grasp.reference_rollout,
the reference the MJX rollout is checked against). models/grasp3 was written on an H100, so
this also checks that a GPU checkpoint restores on a CPU machine.
"""

import os

import jax
import numpy as np
import pytest

import envs
from envs.grasp import expand_grasp3, reference_rollout
from experiments.sample import load_run, surrogate_scores

MODELS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "models")
SHIPPED = [name for name in envs.GRASP_TARGET_NAMES if os.path.isdir(os.path.join(MODELS, name))]
# Required shares of the top-10 by surrogate, and of all 512 samples, that grasp in one try.
# grasp3's policy succeeds 92% of the time and its top-25 250 of 250 re-tries; grasp7's policy
# (trained on MJX on an H200) 83-87% of 512 samples over keys 0-4 on the 2-core CPU, its top-10
# by surrogate 10 of 10 with every key. The floors: 9 of 10, and 70% of 512 (P(< 70% of 512 |
# p = 0.84) < 1e-15).
MIN_TOP10 = {"grasp3": 0.8, "grasp7": 0.9}
MIN_POLICY = {"grasp3": 0.8, "grasp7": 0.7}


@pytest.mark.skipif(not SHIPPED, reason="no shipped grasp policy in models/")
@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_policy_top_samples_succeed(name):
    cfg, built, state = load_run(os.path.join(MODELS, name))
    assert cfg.target == name
    sample = jax.jit(built.flow.sample_and_log_prob, static_argnums=2)
    x, log_p = sample(state.flow_params, jax.random.key(0), 512)
    assert np.all(np.isfinite(np.asarray(log_p)))
    f = np.asarray(jax.jit(built.trainer.surrogate.apply)(state.sur_params, x))
    top = np.argsort(-f, kind="stable")[:10]
    x7 = np.asarray(expand_grasp3(x)) if name == "grasp3" else np.asarray(x)
    _, success, _ = reference_rollout(x7)  # every attempt on its own: the top-10's are a subset
    top10 = np.mean(success[top])
    assert top10 >= MIN_TOP10[name], f"{name}: top-10 by surrogate succeeded {top10:.2f}"
    assert np.mean(success) >= MIN_POLICY[name], f"{name}: policy samples succeeded {np.mean(success):.2f}"


# Samples (4096 drawn with key 0, the first 256 kept) with their log-densities, and the
# log-densities at 256 points uniform in the box, of the shipped policies: grasp3's as the code
# wrote them before the rq-spline conditioner dropped the two edge slopes per dimension
# that distrax ignores (its checkpoint was converted by deleting exactly those output
# columns, legacy_edge_slope_columns in flowps_jax/flows/rq_spline.py), grasp7's as the current
# code wrote them on the 2-core CPU from its H200 checkpoint; the policies must reproduce these to
# float32 round-off (they did bitwise on the CPU that recorded them).
# The log-densities sum eight layers' log-determinants in float32: at the box points a float64
# evaluation of the same parameters differs from the float32 one by up to 7.6e-4 (the grasp7
# policy shipped before this one; 3.7e-4 grasp3), and float32 on another x86 CPU (its
# vectorised exp / log) differs from the recorded values by up to 3.0e-4, so log-densities are
# compared to 1e-3, far below what a changed parameter or layer order moves (order 1).
# The samples themselves: float32 on an H200 (jax 0.11) differs from the recorded CPU samples by
# up to 3.6e-5 (the grasp7 policy shipped before), so they are compared to 2e-4.
REFERENCE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data", "shipped_policy_samples.npz")
LOG_P_ATOL = 1e-3
X_ATOL = 2e-4


@pytest.mark.skipif(not SHIPPED, reason="no shipped grasp policy in models/")
@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_policy_reproduces_its_recorded_samples(name):
    ref = np.load(REFERENCE)
    _, built, state = load_run(os.path.join(MODELS, name))
    x, log_p = jax.jit(built.flow.sample_and_log_prob, static_argnums=2)(state.flow_params, jax.random.key(0), 4096)
    np.testing.assert_allclose(np.asarray(x)[:256], ref[f"{name}_x"], rtol=0, atol=X_ATOL)
    np.testing.assert_allclose(np.asarray(log_p)[:256], ref[f"{name}_log_p"], rtol=0, atol=LOG_P_ATOL)
    # log_prob (the inverse pass) at 256 points drawn uniformly in the box
    lp = jax.jit(built.flow.log_prob)(state.flow_params, ref[f"{name}_points"])
    np.testing.assert_allclose(np.asarray(lp), ref[f"{name}_points_log_p"], rtol=0, atol=LOG_P_ATOL)


@pytest.mark.skipif(not SHIPPED, reason="no shipped grasp policy in models/")
def test_sample_script_reevaluates_a_shipped_policy_in_plain_mujoco(tmp_path):
    from experiments.sample import sample

    name = SHIPPED[0]
    out = tmp_path / "s.npz"
    lines = []
    arrays = sample(os.path.join(MODELS, name), num_samples=200, out=str(out), reevaluate=True, top_k=5,
                    retries=2, simulator="mujoco", eval_batch=200, retry_by_dim=True, smoothed_ranking=16,
                    log=lines.append)
    assert out.exists() and (tmp_path / "ranking.md").exists() and (tmp_path / "samples.png").exists()
    assert arrays["success"].shape == (200,) and arrays["success"].mean() >= 0.5
    assert int(arrays["num_yaw_modes"]) >= 2
    assert (tmp_path / "yaw_modes.png").exists()
    start = arrays["start_floor"] | arrays["start_brick"]
    assert start.shape == (200,) and not (start & arrays["success"]).any()  # a start in penetration never succeeds
    assert arrays["top_surrogate_retry_success"].shape == (5,)
    assert arrays["top_surrogate_retry_success"].mean() >= 0.8
    # --retry_by_dim: 5 x 2 re-tries per noisy dimension; failed re-tries counted by where they start
    by_dim = arrays["top_surrogate_retry_by_dim"]
    dims = 3 if name == "grasp3" else 7
    assert by_dim.shape == (dims,) and np.all((0 <= by_dim) & (by_dim <= 1))
    np.testing.assert_allclose(by_dim * 10, np.round(by_dim * 10), atol=1e-5)
    failed = int(arrays["top_surrogate_failed_retries"])
    assert failed == round(10 * (1 - arrays["top_surrogate_retry_success"].mean()))
    assert 0 <= arrays["top_surrogate_failed_retries_floor"] <= failed
    assert 0 <= arrays["top_surrogate_failed_retries_brick"] <= failed
    assert any(l.startswith("retry success of the top 5 by surrogate with the noise in one dimension only") for l in lines)
    # --smoothed_ranking: the top 5 by the surrogate averaged over 16 noisy copies, re-tried as the others
    smoothed = arrays["smoothed_surrogate"]
    assert smoothed.shape == (200,) and np.all(np.isfinite(smoothed))
    np.testing.assert_array_equal(arrays["top_smoothed_idx"], np.argsort(-smoothed, kind="stable")[:5])
    rate = arrays["top_smoothed_retry_success"]
    assert rate.shape == (5,) and np.all((0 <= rate) & (rate <= 1))
    assert "By the surrogate smoothed over the re-try noise (16 noisy copies" in (tmp_path / "ranking.md").read_text()
    assert any("; by smoothed surrogate: " in l for l in lines)


@pytest.mark.skipif(not SHIPPED, reason="no shipped grasp policy in models/")
def test_simulator_override_rejects_an_unknown_backend():
    from experiments import configs

    with pytest.raises(configs.ConfigError, match="--simulator must be mjx or mujoco, got 'bullet'"):
        load_run(os.path.join(MODELS, SHIPPED[0]), "bullet")


# The conditional policy shipped for every brick pose (models/grasp3_pose, trained on plain MuJoCo
# on the 2-core CPU): at four of the 100 held-out poses its samples and its top-10 by surrogate grasp
# (at 200 samples per pose its policy samples succeed 0.936 over the 100 poses, 0.885 at the worst);
# its samples at the first held-out pose were recorded on that CPU, compared as grasp3's and grasp7's.
POSE_DIR = os.path.join(MODELS, "grasp3_pose")
POSE_IDX = (0, 25, 50, 75)
POSE_MIN_POLICY = 0.8
POSE_MIN_TOP10 = 0.85


def _pose_samples(built, state, c, n, key):
    import jax.numpy as jnp

    e = built.target.features(jnp.asarray(c)[None])[0]
    draw = jax.jit(lambda p, k: built.flow.sample_and_log_prob(p, k, n, context=e))
    x, log_p = draw(state.flow_params, key)
    f = jax.jit(lambda p, y: surrogate_scores(built.trainer.surrogate, p, 1.0, y, e))(state.sur_params, x)
    return np.asarray(x), np.asarray(log_p), np.asarray(f)


def _pose_attempts(built, state, to7=lambda x: x):
    """At the held-out poses POSE_IDX, 256 policy samples each (key j at the j-th pose), all
    simulated in one plain-MuJoCo batch with each brick at its pose: (contexts, success (P, 256),
    the top-10 by surrogate's share of successes pooled over the poses). ``to7`` maps actions to grasp7."""
    contexts = built.target.eval_contexts[list(POSE_IDX)]
    draws = [_pose_samples(built, state, c, 256, jax.random.key(j)) for j, c in enumerate(contexts)]
    assert all(np.all(np.isfinite(log_p)) for _, log_p, _ in draws)
    x7 = np.asarray(to7(np.concatenate([x for x, _, _ in draws])))
    _, success, _ = reference_rollout(x7, c=np.repeat(contexts, 256, axis=0))
    success = success.reshape(len(POSE_IDX), 256)
    top10 = np.mean([success[j][np.argsort(-f, kind="stable")[:10]] for j, (_, _, f) in enumerate(draws)])
    return contexts, success, top10


@pytest.fixture(scope="module")
def pose_run():
    if not os.path.isdir(POSE_DIR):
        pytest.skip("no shipped grasp pose policy in models/")
    return load_run(POSE_DIR, "mujoco")


def test_shipped_pose_policy_grasps_at_held_out_poses(pose_run):
    cfg, built, state = pose_run
    assert cfg.target == "grasp3_pose"
    contexts, success, top10 = _pose_attempts(built, state, expand_grasp3)
    for j in range(len(POSE_IDX)):
        c = np.round(contexts[j], 3)
        assert success[j].mean() >= POSE_MIN_POLICY, f"pose {c}: policy samples succeeded {success[j].mean():.2f}"
    # the top-10s pooled over the four poses (38 of 40 when recorded: 9 or 10 at each pose)
    assert top10 >= POSE_MIN_TOP10, f"top-10 by surrogate at the four poses succeeded {top10:.2f}"


# The 7-DOF pose policy (models/grasp7_pose, trained 3,000 epochs x 2,000 attempts on MJX on an H200,
# its conditioners reading the pose through a K = 4 Fourier encoding): its own samples succeed about
# three times in four (0.736 over the 100 held-out poses in plain MuJoCo). At the four poses below
# with these keys, on the 2-core CPU that shipped it: policy samples 0.695 / 0.863 / 0.715 / 0.773
# (0.762 pooled over 1,024; the floor 0.6 is 12 standard errors below, above the 0.284 of the policy
# without the encoding that shipped before), top-10s 36 of 40.
POSE7_DIR = os.path.join(MODELS, "grasp7_pose")
POSE7_MIN_POLICY = 0.6
POSE7_MIN_TOP10 = 0.7


@pytest.mark.skipif(not os.path.isdir(POSE7_DIR), reason="no shipped grasp7 pose policy in models/")
def test_shipped_grasp7_pose_policy_grasps_at_held_out_poses():
    cfg, built, state = load_run(POSE7_DIR, "mujoco")
    assert cfg.target == "grasp7_pose"
    _, success, top10 = _pose_attempts(built, state)
    assert success.mean() >= POSE7_MIN_POLICY, f"policy samples succeeded {success.mean():.3f} at the four poses"
    assert top10 >= POSE7_MIN_TOP10, f"top-10 by surrogate at the four poses succeeded {top10:.2f}"


def test_shipped_pose_policy_reproduces_its_recorded_samples(pose_run):
    ref = np.load(REFERENCE)
    _, built, state = pose_run
    c = built.target.eval_contexts[0]
    np.testing.assert_array_equal(c, ref["grasp3_pose_context"])
    x, log_p, _ = _pose_samples(built, state, c, 4096, jax.random.key(0))
    np.testing.assert_allclose(x[:256], ref["grasp3_pose_x"], rtol=0, atol=X_ATOL)
    np.testing.assert_allclose(log_p[:256], ref["grasp3_pose_log_p"], rtol=0, atol=LOG_P_ATOL)


def test_sample_script_rechecks_the_pose_policy_at_one_pose(tmp_path, pose_run):
    from experiments.sample import sample

    out = tmp_path / "s.npz"
    lines = []
    arrays = sample(POSE_DIR, num_samples=200, out=str(out), reevaluate=True, top_k=3, retries=2,
                    simulator="mujoco", eval_batch=200, context="0.62,-0.03,1.2", render=True, log=lines.append)
    np.testing.assert_allclose(arrays["context"], [0.62, -0.03, 1.2], rtol=1e-6)
    assert arrays["success"].shape == (200,) and arrays["success"].mean() >= 0.8
    assert arrays["top_surrogate_retry_success"].shape == (3,)
    assert np.all(np.isfinite(arrays["top_surrogate_retry_success"]))
    # start classes read the grasp on the brick at c: a start in penetration never succeeds,
    # and the on-brick grasps of this policy do not start in the floor
    start = arrays["start_floor"] | arrays["start_brick"]
    assert not (start & arrays["success"]).any() and start.mean() < 0.1
    assert int(arrays["num_yaw_modes"]) >= 1 and (tmp_path / "yaw_modes.png").exists()
    assert any(l.startswith("re-evaluated 200 samples") and "success rate" in l for l in lines)
    assert (tmp_path / "top_surrogate_attempts.png").exists()  # rendered with the brick at c
