"""A user's own reward (envs/custom.py): the README example as written, JAX and host rewards
through jit and vmap, training on a 3-D reward, and the one-line errors."""

import pathlib
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from flowps_jax.sweep import make_grid_runner, stack_trees, take
from flowps_jax.train import make_trainer

README = pathlib.Path(__file__).resolve().parents[1] / "README.md"
BOX = ([-1.0, -1.0, -1.0], [1.0, 1.0, 1.0])


def _readme_block() -> str:
    """The first python block of the README's "Bring your own reward" section."""
    text = README.read_text()
    section = text.split("## Bring your own reward", 1)[1].split("\n## ", 1)[0]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


@pytest.fixture(scope="module")
def readme():
    """The README example, run as written (host numpy reward, 40 epochs)."""
    namespace = {"__name__": "readme_example"}
    exec(compile(_readme_block(), str(README), "exec"), namespace)  # noqa: S102
    return namespace


_SAMPLERS = {}


def _near_peak(flow, params, peak, n=4000):
    """Share of n policy samples within 0.5 of the peak (the uniform on [-1, 1]^3: 0.065)."""
    sample = _SAMPLERS.setdefault(id(flow), jax.jit(flow.sample_and_log_prob, static_argnums=2))
    x, _ = sample(params, jax.random.key(5), n)
    return float(jnp.mean(jnp.linalg.norm(x - jnp.asarray(peak, jnp.float32), axis=1) < 0.5))


def test_readme_example_moves_mass_to_the_peak(readme):
    ns = readme
    peak, flow, target = ns["PEAK"], ns["flow"], ns["target"]
    before = _near_peak(flow, ns["state"].flow_params, peak)
    after = _near_peak(flow, ns["trained"].flow_params, peak)
    # Pre-trained towards the uniform (share 0.065). 100 pre-training steps leave it short of
    # the corners, and the share moves with the backend's round-off: 0.044 on CPU, 0.051 with
    # TF32-rounded dot inputs. The band tells it from the untrained flow (N(0, I) mapped into
    # the box: 0.0) and from a trained one (> 0.5 below).
    assert 0.025 < before < 0.13, before
    assert after > 0.5, (before, after)
    # the example's own print: new candidates of the trained policy
    assert np.mean(np.linalg.norm(np.asarray(ns["x"]) - peak, axis=1) < 0.5) > 0.5
    rewards = np.asarray(ns["per_epoch"]["reward_mean"])
    assert rewards[-5:].mean() > rewards[:5].mean() + 3.0
    assert target.info["host"] and target.dim == 3 and target.name == "rig"
    # NaN where x_3 > 0.9: counted, never in the buffer
    assert int(np.sum(ns["per_epoch"]["nonfinite_count"])) > 0
    buffer = ns["trained"].buffer
    assert np.all(np.asarray(buffer.x)[np.asarray(buffer.valid)][:, 2] <= 0.9)


def test_jax_reward_trains_from_the_same_pretrained_state(readme):
    """The README's reward in jax.numpy: same first epoch as the host reward, mass moves."""
    ns = readme
    peak = jnp.asarray(ns["PEAK"], jnp.float32)

    def bump(x):
        r = -jnp.sum((x - peak) ** 2, axis=1) / 0.18
        return jnp.where(x[:, 2] > 0.9, jnp.nan, r)

    target = envs.target_from_reward(bump, *BOX)
    assert not target.info["host"]
    trainer = make_trainer(ns["flow"], target, ns["config"])
    trained, per_epoch = jax.jit(trainer.run_chunk, static_argnums=1)(ns["state"], 40)
    # epoch 0 draws the same samples as the README's run: the same rewards
    for k in ("reward_mean", "reward_max", "nonfinite_count", "sigma"):
        np.testing.assert_allclose(per_epoch[k][0], ns["per_epoch"][k][0], rtol=1e-5, err_msg=k)
    before = _near_peak(ns["flow"], ns["state"].flow_params, peak)
    after = _near_peak(ns["flow"], trained.flow_params, peak)
    assert after > 0.5 and after > 5 * before, (before, after)


def test_host_reward_in_a_vmapped_grid_is_one_flat_call_per_epoch(readme):
    """A grid of 2 runs through flowps_jax.sweep's GridRunner (jit of vmap): one host call of
    2 x 256 rows per epoch; run 0 starts exactly like the README's single run; both move mass."""
    ns = readme
    shapes = []

    def counted(x):
        shapes.append(x.shape)
        return ns["rig"](x)

    target = envs.target_from_reward(counted, *BOX, host=True)
    probe_calls = len(shapes)
    runner = make_grid_runner(make_trainer(ns["flow"], target, ns["config"]))
    state = ns["state"]
    states = runner.place(stack_trees([state, state.replace(key=jax.random.key(9))]))
    trained, metrics = runner.run_chunk(states, 40)
    jax.block_until_ready(trained)
    assert shapes[probe_calls:] == [(2 * 256, 3)] * 40
    np.testing.assert_allclose(metrics["reward_mean"][0, 0], ns["per_epoch"]["reward_mean"][0], rtol=1e-5)
    assert not np.allclose(metrics["reward_mean"][0], metrics["reward_mean"][1])
    for g in range(2):
        assert _near_peak(ns["flow"], take(trained.flow_params, g), ns["PEAK"]) > 0.5


def test_rewards_see_only_the_box_and_agree_across_backends():
    seen = []

    def host_fn(x):
        seen.append(np.array(x))
        return np.sum(x, axis=1).astype(np.float64)

    host = envs.target_from_reward(host_fn, [0.0, -2.0], [1.0, 2.0], host=True, probe=0)
    jnp_target = envs.make_target(lambda x: jnp.sum(x, axis=1), low=[0.0, -2.0], high=[1.0, 2.0])
    x = np.array([[0.5, 0.5], [3.0, -5.0], [np.nan, 1.0], [-np.inf, 0.0]], np.float32)
    expected = np.array([1.0, 1.0 - 2.0, 0.5 + 0.0, 0.5 + 0.0], np.float32)  # clipped; centre
    for t in (host, jnp_target):
        r = jax.jit(t.reward)(x)
        assert r.dtype == jnp.float32 and r.shape == (4,)
        np.testing.assert_array_equal(np.asarray(r), expected)
    assert seen[-1].dtype == np.float32 and np.all(np.isfinite(seen[-1]))
    # nested vmap: one call with all 2 * 3 * 4 rows, results in place
    xs = np.broadcast_to(x, (2, 3, 4, 2)) * np.arange(1, 4, dtype=np.float32)[None, :, None, None]
    calls = len(seen)
    out = jax.jit(jax.vmap(jax.vmap(host.reward)))(xs)
    assert len(seen) == calls + 1 and seen[-1].shape == (24, 2)
    np.testing.assert_array_equal(np.asarray(out), np.asarray(jax.jit(jax.vmap(jax.vmap(jnp_target.reward)))(xs)))
    out = jax.jit(lambda y: host.evaluate(None, y))(x)
    assert set(out) == {"mean_reward", "max_reward", "nonfinite_rate"}
    assert float(out["max_reward"]) == 1.0 and float(out["nonfinite_rate"]) == 0.0


def test_default_evaluate_counts_nonfinite_rewards():
    target = envs.target_from_reward(lambda x: jnp.where(x[:, 0] > 0, -jnp.inf, x[:, 0]), [-1.0], [1.0])
    out = jax.jit(lambda y: target.evaluate(None, y))(jnp.array([[-0.5], [0.5], [-0.25], [1.0]]))
    assert float(out["nonfinite_rate"]) == 0.5
    assert float(out["mean_reward"]) == pytest.approx(-0.375)
    assert float(out["max_reward"]) == -0.25


@pytest.mark.parametrize("low, high, message", [
    ([0.0, 0.0], [1.0], "low has 2 values but high has 1"),
    ([0.0, 1.0], [1.0, 1.0], r"low\[1\]=1.0 >= high\[1\]=1.0"),
    ([0.0, 2.0], [1.0, 1.0], r"low\[1\]=2.0 >= high\[1\]=1.0"),
    ([0.0, np.nan], [1.0, 1.0], r"finite, got low=\[0.0, nan\]"),
    ([0.0, 0.0], [1.0, np.inf], r"finite, got low=\[0.0, 0.0\] and high=\[1.0, inf\]"),
    (0.0, 1.0, r"low must be a 1-D sequence of D >= 1 numbers, got shape \(\)"),
    ([], [], r"got shape \(0,\)"),
    ([0.0], ["a"], "high must be a sequence of numbers"),
    ([1.0], [1.0 + 1e-9], r"in float32"),
])
def test_a_wrong_box_is_a_one_line_error(low, high, message):
    with pytest.raises(ValueError, match=message) as err:
        envs.target_from_reward(lambda x: x[:, 0], low, high)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("host", [False, True])
@pytest.mark.parametrize("fn, message", [
    (lambda x: x, r"must return shape \(8,\) for a batch x of shape \(8, 2\), got \(8, 2\)"),
    (lambda x: x[:, :1], r"got \(8, 1\)"),
    (lambda x: x.sum(), r"got \(\)"),
    (lambda x: x[:, 0] > 0, "real numbers .* got dtype bool"),
    (lambda x: x[:, 0] * 1j, "got dtype complex"),
    (lambda x: 0.0 * x[:, 0] + np.inf, r"\+inf at x=\[0.5, 0.0\]"),
    (lambda x: 0.0 * x[:, 0] + np.nan, "non-finite at all 8 probe points .* probe=0"),
])
def test_a_wrong_reward_is_a_one_line_error(fn, message, host):
    with pytest.raises(ValueError, match=message) as err:
        envs.target_from_reward(fn, [0.0, -1.0], [1.0, 1.0], host=host)
    assert "\n" not in str(err.value)


def test_other_bad_arguments_are_one_line_errors():
    with pytest.raises(ValueError, match="cannot be traced by JAX .* pass host=True"):
        envs.target_from_reward(lambda x: np.asarray(x)[:, 0], [0.0], [1.0])
    with pytest.raises(ValueError, match="the reward must be callable, got 3"):
        envs.target_from_reward(3, [0.0], [1.0])
    with pytest.raises(ValueError, match="probe must be an int >= 0, got -1"):
        envs.target_from_reward(lambda x: x[:, 0], [0.0], [1.0], probe=-1)
    with pytest.raises(ValueError, match=r"needs the argument\(s\) \['high'\]"):
        envs.make_target(lambda x: x[:, 0], low=[0.0])
    with pytest.raises(ValueError, match=r"takes no argument\(s\) \['n_links'\]; accepted: low, high, host"):
        envs.make_target(lambda x: x[:, 0], low=[0.0], high=[1.0], n_links=2)
    target = envs.target_from_reward(lambda x: x[:, 0], [0.0, 0.0], [1.0, 1.0])
    with pytest.raises(ValueError, match=r"takes x of shape \(N, 2\), got \(4, 3\)"):
        jax.jit(target.reward)(jnp.zeros((4, 3)))
    # probe=0: a NaN-everywhere reward is allowed (the trainer counts every value as a failure)
    nan = envs.target_from_reward(lambda x: jnp.full(x.shape[:1], jnp.nan), [0.0], [1.0], probe=0)
    assert np.all(np.isnan(np.asarray(nan.reward(jnp.zeros((3, 1))))))
