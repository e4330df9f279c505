"""flowps_jax.sweep and experiments/sweep.py: grids, padding, sharding, tables.

The sharded run is a subprocess with 3 forced host devices (XLA_FLAGS must be set
before JAX starts): a grid of 4 configurations (2 seeds x 2 betas), padded to 6 and
sharded over the devices, is checked against 4 sequential, unvmapped runs of the same
configurations on one device (a second subprocess, with the programs train.py uses).
"""

import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments import configs
from experiments import sweep as sweep_script
from flowps_jax import sweep as sweep_lib
from flowps_jax.train import default_hyper

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

_CFG = ('configs.RunConfig(flow="affine", num_layers=2, hidden=8, surrogate_hidden=(8,), batch=32, inner_iters=2, '
        'buffer_size=16, decay_epochs=4.0, eval_samples=64, plot_samples=64, epochs=10, chunk=5, checkpoint_every=10, '
        'pretrain_steps=0)')

# The grid, sharded over 3 forced host devices: rows and final flow parameters.
_SHARDED = r"""
import json, sys
import jax, numpy as np
from experiments import configs, sweep as sweep_script
out = sys.argv[1]
rows, states = sweep_script.sweep(%s, out, seeds=[0, 5], axes={"beta": [0.5, 2.0]}, progress=False,
                                  log=lambda s: None, return_states=True)
leaves = jax.tree.leaves(states.flow_params)
np.savez(out + "/params.npz", *[np.asarray(x) for x in leaves])
print(json.dumps(dict(devices=jax.device_count(), rows=rows)))
""" % _CFG

# The same configurations one by one, unvmapped, on one device, with the programs
# experiments/train.py compiles (so tests/test_experiments.py's cache serves them).
_SEQUENTIAL = r"""
import json, sys
import jax, numpy as np
from experiments import configs
out = sys.argv[1]
rows = json.load(open(out + "/results.json"))["rows"]
built = configs.build(%s)
init = jax.jit(built.trainer.init)
run = jax.jit(built.trainer.run_chunk, static_argnums=1, donate_argnums=0)
evaluate = jax.jit(built.trainer.evaluate, static_argnums=2)
sharded = np.load(out + "/params.npz")
sharded = [sharded["arr_%%d" %% i] for i in range(len(sharded.files))]
param_diff, eval_diff = 0.0, 0.0
for g, row in enumerate(rows):
    s = init(jax.random.key(row["seed"]), built.hyper._replace(beta=np.float32(row["beta"])))
    s, _ = run(s, 5)
    s, _ = run(s, 5)
    ev = evaluate(s, jax.random.fold_in(s.key, 1), 64)
    mine = jax.tree.leaves(s.flow_params)
    param_diff = max(param_diff, max(float(np.max(np.abs(a[g] - np.asarray(b)))) for a, b in zip(sharded, mine)))
    eval_diff = max(eval_diff, max(float(np.max(np.abs(np.asarray(ev[k]) - np.asarray(row[k])))) for k in ev))
print(json.dumps(dict(devices=jax.device_count(), param_diff=param_diff, eval_diff=eval_diff)))
""" % _CFG


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    cache = tmp_path_factory.getbasetemp() / "flowps_jax_cache"  # shared with tests/test_experiments.py
    cache.mkdir(exist_ok=True)
    e = dict(os.environ)
    e.update(PYTHONPATH=ROOT + os.pathsep + e.get("PYTHONPATH", ""), JAX_PLATFORMS="cpu",
             JAX_COMPILATION_CACHE_DIR=str(cache), JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
             JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0")
    return e


def _python(code, args, env):
    res = subprocess.run([sys.executable, "-c", code, *args], cwd=ROOT, env=env, capture_output=True, text=True,
                         timeout=900)
    assert res.returncode == 0, res.stderr[-3000:]
    return json.loads(res.stdout.strip().splitlines()[-1])


def test_sharded_grid_equals_sequential_runs(tmp_path, env):
    out = tmp_path / "sweep"
    three = f"{env.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=3".strip()
    report = _python(_SHARDED, [str(out)], dict(env, XLA_FLAGS=three))
    assert report["devices"] == 3
    check = _python(_SEQUENTIAL, [str(out)], env)
    assert check["devices"] == 1
    # sharding changes the per-device batch of the vmapped program, so XLA may fuse
    # differently: equal up to float32 rounding, not bitwise
    assert check["param_diff"] < 1e-5, check
    assert check["eval_diff"] < 1e-4, check
    rows = report["rows"]
    assert [(r["seed"], r["beta"]) for r in rows] == [(0, 0.5), (0, 2.0), (5, 0.5), (5, 2.0)]
    assert rows[0]["entropy"] != rows[2]["entropy"]  # seeds differ
    header = (out / "results.csv").read_text().splitlines()[0].split(",")
    assert header[:3] == ["config", "seed", "beta"] and "coverage" in header
    assert len((out / "results.md").read_text().strip().splitlines()) == 2 + 4
    for g in range(4):
        assert (out / f"config_{g}.png").stat().st_size > 10_000
    assert json.loads((out / "sweep.json").read_text())["grid"][3] == {"seed": 5, "beta": 2.0}


def test_make_grid_is_the_product_of_seeds_and_axes():
    base = default_hyper()
    grid = sweep_lib.make_grid(base, [0, 1], {"beta": [0.5, 1.0, 10.0]},
                               zipped=[{"decay_epochs": 8000.0}, {"decay_epochs": 4000.0}])
    assert grid.size == 12
    assert grid.labels[0] == {"seed": 0, "decay_epochs": 8000.0, "beta": 0.5}
    assert grid.labels[-1] == {"seed": 1, "decay_epochs": 4000.0, "beta": 10.0}
    np.testing.assert_array_equal(grid.hypers.beta, np.tile([0.5, 1.0, 10.0], 4).astype(np.float32))
    np.testing.assert_array_equal(grid.hypers.alpha_end, np.full(12, float(base.alpha_end), np.float32))
    assert grid.hypers.beta.dtype == jnp.float32
    keys = jax.jit(lambda: grid.keys())()
    np.testing.assert_array_equal(jax.random.key_data(keys[0]), jax.random.key_data(jax.random.key(0)))
    np.testing.assert_array_equal(jax.random.key_data(keys[-1]), jax.random.key_data(jax.random.key(1)))
    with pytest.raises(ValueError, match="unknown hyperparameter 'gamma'"):
        sweep_lib.make_grid(base, [0], {"gamma": [1.0]})
    with pytest.raises(ValueError, match="no values"):
        sweep_lib.make_grid(base, [0], {"beta": []})
    with pytest.raises(ValueError, match="at least one seed"):
        sweep_lib.make_grid(base, [], {})


def test_pad_to_multiple_repeats_the_last_configuration():
    tree = {"a": jnp.arange(5.0), "k": jax.vmap(jax.random.key)(jnp.arange(5, dtype=jnp.uint32))}
    padded, n = jax.jit(lambda t: sweep_lib.pad_to_multiple(t, 4), static_argnums=())(tree)
    assert n == 5 and padded["a"].shape == (8,)
    np.testing.assert_array_equal(padded["a"], [0, 1, 2, 3, 4, 4, 4, 4])
    np.testing.assert_array_equal(jax.random.key_data(padded["k"][7]), jax.random.key_data(tree["k"][4]))
    same, n = sweep_lib.pad_to_multiple(tree, 5)
    assert same is tree and n == 5
    with pytest.raises(ValueError):
        sweep_lib.pad_to_multiple(tree, 0)


def test_single_device_runner_places_the_grid_axis():
    mesh = sweep_lib.config_mesh(jax.devices()[:1])
    assert mesh.axis_names == ("config",)
    runner = sweep_lib.GridRunner(trainer=type("T", (), {"init": staticmethod(lambda k, h: h)})(), mesh=mesh)
    keys, hypers, n = runner.prepare(jax.vmap(jax.random.key)(jnp.arange(3, dtype=jnp.uint32)),
                                     jnp.arange(3.0))
    assert n == 3 and hypers.sharding.spec == jax.sharding.PartitionSpec("config")


def test_parse_grid_presets_and_labels():
    assert sweep_script.parse_grid("beta=0.5,1; alpha_end=1") == {"beta": [0.5, 1.0], "alpha_end": [1.0]}
    for bad in ("beta", "beta=a,b", "beta="):
        with pytest.raises(configs.ConfigError):
            sweep_script.parse_grid(bad)
    cfg, axes, zipped = sweep_script.preset_config("beta", configs.RunConfig(), explicit=("flow",), time_scale=0.1)
    assert cfg.target == "sparse_gmm" and cfg.epochs == 1000 and cfg.decay_epochs == 200.0
    assert cfg.flow == configs.RunConfig().flow  # an explicit flag beats the preset
    assert axes == {"beta": [0.5, 1.0, 10.0, 20.0]} and zipped == []
    cfg, axes, zipped = sweep_script.preset_config("entropy_speed", configs.RunConfig(), time_scale=0.5)
    assert axes == {"decay_epochs": [4000.0, 2000.0]} and cfg.epochs == 5000 and cfg.flow == "affine"
    for name in configs.PRESETS:
        cfg, axes, zipped = sweep_script.preset_config(name, configs.RunConfig())
        grid = sweep_lib.make_grid(configs.hyper_of(cfg), [0], axes, zipped=zipped)
        sweep_script._check_labels(cfg, grid.labels)
    with pytest.raises(configs.ConfigError, match="unknown preset"):
        sweep_script.preset_config("nope", configs.RunConfig())
    with pytest.raises(configs.ConfigError, match="static maximum"):
        sweep_script._check_labels(configs.RunConfig(inner_iters=12), [{"seed": 0, "inner_iters": 24.0}])
    with pytest.raises(configs.ConfigError, match="at grid index 1 must be an integer"):
        sweep_script._check_labels(configs.RunConfig(inner_iters=12), [{"seed": 0, "inner_iters": 3.0},
                                                                      {"seed": 0, "inner_iters": 2.5}])


def test_write_table(tmp_path):
    rows = [{"config": 0, "seed": 0, "beta": 0.5, "coverage": 1.0}, {"config": 1, "seed": 0, "beta": 2.0}]
    sweep_script.write_table(rows, ["config", "seed", "beta", "coverage"], tmp_path / "t.csv", tmp_path / "t.md")
    assert (tmp_path / "t.csv").read_text().splitlines() == ["config,seed,beta,coverage", "0,0,0.5,1.0", "1,0,2.0,"]
    md = (tmp_path / "t.md").read_text().splitlines()
    assert md[0] == "| config | seed | beta | coverage |" and md[2] == "| 0 | 0 | 0.5 | 1 |"


def test_a_sweep_record_from_before_a_new_field_still_matches():
    """sweep.json of an older version (a RunConfig field missing) compares equal at that field's default."""
    cfg = configs.RunConfig()
    record = dict(cfg.to_dict(), grid=[{"seed": 0, "beta": 1.0}])
    old = dict(record)
    del old["flow_lr_decay"]
    assert sweep_script._saved_record(old) == {k: v for k, v in record.items() if k not in configs.RUN_CONTROL}
    changed = dict(old, grid=[{"seed": 1, "beta": 1.0}])
    assert sweep_script._saved_record(changed)["grid"] != record["grid"]
