"""Grids refuse what single runs refuse: one rule (train.HYPER_RULES) for runs, grids and configs.

Every concrete hyperparameter value is checked before it is traced: in ``default_hyper``, an
unvmapped ``trainer.init``, a vmapped one (the grid, through a ``custom_vmap`` rule that sees
the batched values), ``sweep.make_grid``, ``GridRunner.init`` (before its jit) and
``configs.validate``. Only values that are already traced pass unchecked.
"""

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments import configs
from experiments import sweep as sweep_script
from flowps_jax import sweep as sweep_lib
from flowps_jax.buffer import PC_MAX
from flowps_jax.flows import make_flow
from flowps_jax.train import HYPER_RULES, Hyper, TrainConfig, _checked, check_hyper, default_hyper, make_trainer
from tests.cli_driver import drive

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# one bad value per rule, and one good value beside it
BAD = dict(alpha_start=0.0, alpha_end=-0.5, decay_epochs=-1.0, beta=-1.0, p_c=0.5, flow_lr=0.0, surrogate_lr=np.inf,
           inner_iters=0.5)


def _grid_of(name, bad, index, size=3):
    """A Hyper of (size,) arrays, good everywhere except ``name`` at ``index``."""
    good = default_hyper(beta=np.ones(size))  # every field broadcast to (size,)
    values = np.array(getattr(good, name))
    values[index] = bad
    return good._replace(**{name: jnp.asarray(values)})


@pytest.fixture(scope="module")
def trainer():
    import envs

    target = envs.make_target("gmm")
    return make_trainer(make_flow("affine", 2, num_layers=2, hidden=8), target,
                        TrainConfig(batch_size=16, inner_iters=1, buffer_size=8, surrogate_hidden=(8,)))


def test_every_hyper_field_has_a_rule_and_the_p_c_rule_is_methods():
    assert set(HYPER_RULES) == set(Hyper._fields)
    assert PC_MAX == pytest.approx(1.0 / np.sqrt(2.0 * np.pi))
    _, ok = HYPER_RULES["p_c"]
    assert list(ok(np.array([1e-9, 0.3, PC_MAX * (1 - 1e-9), PC_MAX, 0.5, 0.0, -0.1]))) == [
        True, True, True, False, False, False, False]
    check_hyper(default_hyper(inner_iters=np.inf))  # inf = all of TrainConfig.inner_iters
    with pytest.raises(ValueError, match="inner_iters=nan"):
        check_hyper(default_hyper()._replace(inner_iters=jnp.float32(np.nan)))


@pytest.mark.parametrize("name", sorted(BAD))
def test_make_grid_names_field_value_and_index(name):
    axes = {name: [float(getattr(default_hyper(), name)), BAD[name]]}
    with pytest.raises(ValueError) as err:
        sweep_lib.make_grid(default_hyper(), [0, 1], axes)
    message = str(err.value)
    assert "\n" not in message
    must = "be finite and" if not np.isfinite(BAD[name]) else "be"
    assert message == f"hyperparameter {name}={BAD[name]:.6g} at grid index 1 must {must} {HYPER_RULES[name][0]}"


def test_make_grid_zipped_and_later_index():
    # order: seed, zipped setting, axes: (0.3, 1), (0.3, 2), (0.45, 1), ... -> the first bad one is index 2
    with pytest.raises(ValueError, match=r"p_c=0\.45 at grid index 2 must be in \(0, 1/sqrt\(2 pi\) = 0\.39894\)"):
        sweep_lib.make_grid(default_hyper(), [0], {"beta": [1.0, 2.0]}, zipped=[{"p_c": 0.3}, {"p_c": 0.45}])
    grid = sweep_lib.make_grid(default_hyper(), [0, 1], {"beta": [0.0, 2.0]})  # the edges of the ranges pass
    assert grid.size == 4


def test_vmapped_init_checks_a_concrete_grid(trainer):
    keys = jax.vmap(jax.random.key)(jnp.arange(3, dtype=jnp.uint32))
    bad = _grid_of("p_c", 0.5, 2)
    with pytest.raises(ValueError, match=r"hyperparameter p_c=0\.5 at grid index 2 must be in"):
        jax.vmap(trainer.init)(keys, bad)
    with pytest.raises(ValueError, match=r"hyperparameter beta=-1 at grid index 1 must be >= 0"):
        jax.vmap(trainer.init)(keys, _grid_of("beta", -1.0, 1))
    # nested vmaps (seeds x betas) check at the outer level, with both indices
    nested = Hyper(*[jnp.stack([v, v]) for v in _grid_of("beta", -1.0, 1)])
    with pytest.raises(ValueError, match=r"beta=-1 at grid index \(0, 1\)"):
        jax.vmap(jax.vmap(trainer.init, in_axes=(None, 0)), in_axes=(0, 0))(keys[:2], nested)
    # an unvmapped init of scalars
    with pytest.raises(ValueError, match=r"p_c=0\.5 must be in"):
        trainer.init(keys[0], default_hyper()._replace(p_c=jnp.float32(0.5)))
    # a good grid goes through: the check is the identity on the values, vmapped (concrete) or
    # jitted (traced); an unjitted vmapped init runs op by op, too slow for this test, so the
    # check itself is run here and the whole init only traced
    good = _grid_of("beta", 2.0, 1)
    np.testing.assert_array_equal(np.asarray(jax.vmap(_checked)(good).beta), [1.0, 2.0, 1.0])
    np.testing.assert_array_equal(np.asarray(jax.jit(jax.vmap(_checked))(good).p_c), np.asarray(good.p_c))
    shapes = jax.eval_shape(jax.vmap(trainer.init), keys, good)
    assert shapes.hyper.beta.shape == (3,)


def test_grid_runner_checks_before_its_jit(trainer):
    runner = sweep_lib.make_grid_runner(trainer, jax.devices()[:1])
    keys = jax.vmap(jax.random.key)(jnp.arange(3, dtype=jnp.uint32))
    keys, hypers, n = runner.prepare(keys, _grid_of("decay_epochs", -5.0, 1))
    with pytest.raises(ValueError, match=r"decay_epochs=-5 at grid index 1 must be >= 0"):
        runner.init(keys, hypers)
    # inside a caller's own jit (here: eval_shape) the values are traced: nothing to check (documented limit)
    assert jax.eval_shape(jax.vmap(trainer.init), keys, hypers).hyper.decay_epochs.shape == (3,)


def test_run_configs_use_the_same_rule():
    for name in ("alpha_start", "alpha_end", "decay_epochs", "beta", "p_c", "flow_lr", "surrogate_lr"):
        with pytest.raises(configs.ConfigError) as err:
            configs.validate(configs.RunConfig(**{name: BAD[name]}))
        must = "be finite and" if not np.isfinite(BAD[name]) else "be"
        assert str(err.value) == f"--{name}={BAD[name]:.6g} must {must} {HYPER_RULES[name][0]}"
    with pytest.raises(configs.ConfigError, match="--beta must be a number, got 'x'"):
        configs.validate(configs.RunConfig(beta="x"))
    with pytest.raises(configs.ConfigError, match=r"p_c=0\.5 at grid index 1"):
        sweep_script.sweep(configs.RunConfig(), "/nonexistent/never", seeds=[0], axes={"p_c": [0.3, 0.5]},
                           progress=False, log=lambda s: None)
    assert not os.path.exists("/nonexistent/never")


def test_cli_refuses_a_bad_grid_with_one_line_and_writes_nothing(tmp_path):
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""), JAX_PLATFORMS="cpu")
    cases = [
        (["--grid=p_c=0.3,0.5"], "hyperparameter p_c=0.5 at grid index 1 must be in (0, 1/sqrt(2 pi) = 0.39894)"),
        (["--grid=beta=1,-2", "--seeds=0,1"], "hyperparameter beta=-2 at grid index 1 must be >= 0"),
        (["--beta=-2"], "--beta=-2 must be >= 0"),
        (["--stop_after_s=0"], "--stop_after_s must be a positive number of seconds, got 0.0"),
        (["--top_k=-1"], "--top_k must be an integer >= 0, got -1"),
    ]
    argv = [[*a, f"--workdir={tmp_path / str(i)}", "--progress=false"] for i, (a, _) in enumerate(cases)]
    results = drive("experiments.sweep", argv, env, timeout=300)  # one interpreter (tests/cli_driver.py)
    for (args, message), (rc, _, err) in zip(cases, results):
        lines = [ln for ln in err.strip().splitlines() if ln.strip() and "warp" not in ln]
        assert rc == 2 and lines[-1] == f"sweep.py: error: {message}", (args, rc, err[-2000:])
    assert os.listdir(tmp_path) == []
