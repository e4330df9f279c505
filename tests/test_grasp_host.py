"""The plain-MuJoCo backend of the grasp targets (envs/grasp_host.py) through jit and vmap."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs import grasp
from envs.grasp_model import GraspConfig
from envs.grasp_reference import reference_rollout

# centred top-down grasps (yaw 0, pi, pi/2), one 20 cm away, one wider than the brick, one inside it
X7 = np.array([
    [0.6, 0.0, 0.009, 0.0, 0.0, 0.0, 0.005],
    [0.6, 0.0, 0.009, 0.0, 0.0, math.pi, 0.005],
    [0.6, 0.0, 0.009, 0.0, 0.0, math.pi / 2, 0.005],
    [0.7, 0.1, 0.009, 0.0, 0.0, 0.0, 0.005],
    [0.6, 0.0, 0.009, 0.0, 0.0, 0.0, 0.08],
    [0.6, 0.0, 0.002, 0.0, 0.0, 0.0, 0.005],
], np.float32)


def test_host_rollout_equals_the_reference_under_jit():
    target = envs.make_target("grasp7", backend="mujoco")
    rollout = target.info["rollout"]
    reward, success, info = jax.jit(rollout)(X7)
    ref_r, ref_s, ref_info = reference_rollout(X7, GraspConfig())
    assert reward.dtype == jnp.float32 and success.dtype == jnp.bool_
    np.testing.assert_allclose(np.asarray(reward), ref_r, rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(np.asarray(success), ref_s)
    np.testing.assert_array_equal(np.asarray(success), [True, True, True, False, False, False])
    for key in ("lift", "contact_left", "contact_right", "start_penetration", "nonfinite"):
        np.testing.assert_allclose(np.asarray(info[key]), ref_info[key], atol=1e-6)
    assert info["brick_pos"].shape == (len(X7), 3)
    assert bool(info["start_penetration"][-1])


def test_host_backend_vmaps_and_matches_mjx_on_the_hand_designed_cases():
    host = envs.make_target("grasp3", backend="mujoco")
    x3 = X7[:5, [0, 1, 5]]
    batched = jax.jit(jax.vmap(host.reward))(np.stack([x3, x3[::-1]]))
    assert batched.shape == (2, 5)
    np.testing.assert_allclose(np.asarray(batched[1]), np.asarray(batched[0])[::-1], rtol=1e-6)
    out = jax.jit(lambda x: host.evaluate(None, x))(x3)
    # yaw 0, pi, pi/2 succeed; 20 cm away fails (x3 drops the gap: the 5th is centred again)
    assert float(out["success_rate"]) == pytest.approx(4 / 5)


def test_nonfinite_actions_fail_cleanly_on_the_host_backend():
    target = envs.make_target("grasp7", backend="mujoco")
    x = X7[:2].copy()
    x[1, 3] = np.nan
    reward, success, info = target.info["rollout"](x)
    assert np.all(np.isfinite(np.asarray(reward)))
    np.testing.assert_array_equal(np.asarray(success), [True, False])
    assert bool(info["nonfinite"][1])


def test_unknown_backend_is_a_one_line_error():
    with pytest.raises(ValueError, match="unknown grasp backend 'bullet'; valid: mjx, mujoco"):
        grasp.make_grasp_target("grasp3", backend="bullet")


def test_training_epochs_run_with_the_host_backend_inside_the_jitted_scan():
    from flowps_jax.flows import make_flow
    from flowps_jax.train import TrainConfig, default_hyper, make_trainer

    target = envs.make_target("grasp3", backend="mujoco")
    flow = make_flow("rq_spline", 3, num_layers=2, hidden=16, box=(target.low, target.high))
    trainer = make_trainer(flow, target, TrainConfig(batch_size=32, inner_iters=2, buffer_size=16))
    state = trainer.init(jax.random.PRNGKey(0), default_hyper(alpha_start=1.0, decay_epochs=1.0))
    calls = target.info["rollout"].num_calls
    state, metrics = jax.jit(trainer.run_chunk, static_argnums=1)(state, 3)
    assert target.info["rollout"].num_calls == calls + 3  # one simulation of 32 attempts per epoch
    assert int(state.epoch) == 3 and int(state.num_evaluations) == 96
    assert np.all(np.isfinite(np.asarray(metrics["loss"])))
    assert np.all(np.asarray(metrics["reward_max"]) <= 2.08)  # r = s + r_l <= log N(0; 0, v)
