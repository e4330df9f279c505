"""experiments/sweep.py on a grasp target: a run stopped by its deadline and resumed is the uninterrupted one.

grasp3 with the plain-MuJoCo backend (``jax.pure_callback``, fast to compile on a CPU), 2 seeds
vmapped as one program, 16 attempts per seed and epoch, 8 epochs in chunks of 2 with a
checkpoint every 4. One run goes through; the other is stopped twice by a deadline already
past (after its first chunk, off a checkpoint boundary, so the stop writes its own checkpoint;
then after its second, on a boundary) and finished by a third call. The calls share one
process, so the compiled chunks are reused (``sweep._program``), as a rerun on the GPU would
compile the same programs again: the trajectories must agree bitwise.
"""

import json
import shutil

import jax
import numpy as np
import pytest

from experiments import configs
from experiments import sample as sample_mod
from experiments import sweep as sweep_script
from experiments.records import read_jsonl
from flowps_jax import checkpoint as ckpt

CFG = configs.RunConfig(target="grasp3", target_kwargs={"backend": "mujoco"}, flow="affine", num_layers=2, hidden=8,
                        surrogate_hidden=(8,), batch=16, inner_iters=2, buffer_size=16, alpha_start=1.0,
                        decay_epochs=4.0, eval_samples=32, plot_samples=32, epochs=8, chunk=2, checkpoint_every=4,
                        pretrain_steps=0)
KW = dict(seeds=[0, 1], progress=False, figures=False, top_k=4, retries=2, log=lambda s: None, return_states=True)


def _leaves(tree):
    out = []
    for x in jax.tree.leaves(tree):
        if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            x = jax.random.key_data(x)
        out.append(np.asarray(x))
    return out


def _without_wall(records):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in records]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("grasp_sweep")
    rollout = configs.build(CFG).target.info["rollout"]  # the process's one HostRollout of this config
    calls = rollout.num_calls
    full_rows, full = sweep_script.sweep(CFG, str(root / "full"), **KW)
    calls = rollout.num_calls - calls
    cut = root / "cut"
    first, _ = sweep_script.sweep(CFG, str(cut), deadline=0.0, **KW)
    first_step = ckpt.latest_step(cut)
    second, _ = sweep_script.sweep(CFG, str(cut), deadline=0.0, **KW)
    second_step = ckpt.latest_step(cut)
    shutil.copytree(cut, root / "src")  # the run at epoch 4: a source for --init_from
    rows, resumed = sweep_script.sweep(CFG, str(cut), **KW)
    return dict(root=root, full_rows=full_rows, full=full, calls=calls, first=first, second=second,
                steps=(first_step, second_step), rows=rows, resumed=resumed)


def test_stopped_and_resumed_equals_uninterrupted_bitwise(runs):
    root = runs["root"]
    assert runs["first"] is None and runs["second"] is None  # stopped: no final yardsticks
    assert runs["steps"] == (2, 4)  # a checkpoint of its own off the boundary, then the boundary's
    a, b = _leaves(runs["full"]), _leaves(runs["resumed"])
    assert len(a) == len(b)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert runs["rows"] == runs["full_rows"]
    assert _without_wall(read_jsonl(str(root / "cut" / "metrics.jsonl"))) == _without_wall(
        read_jsonl(str(root / "full" / "metrics.jsonl")))
    res = json.loads((root / "cut" / "results.json").read_text())
    assert res["epochs"] == 8 and res["wall_s"] > 0


def test_each_seed_simulates_its_own_batch_in_one_flat_callback(runs):
    state = runs["full"]
    np.testing.assert_array_equal(state.num_evaluations, [8 * 16, 8 * 16])
    np.testing.assert_array_equal(state.epoch, [8, 8])
    # one simulation per epoch for both seeds (vmap_method="expand_dims"), two for the final
    # evaluation (trainer.evaluate calls target.evaluate and, for reward_mean, target.reward),
    # one for all configurations' top-k re-tries
    assert runs["calls"] == 8 + 2 + 1
    assert runs["full_rows"][0]["entropy"] != runs["full_rows"][1]["entropy"]  # the seeds differ


def test_grasp_yardsticks_per_configuration(runs):
    root = runs["root"]
    for row in runs["full_rows"]:
        for key in ("success_rate", "num_yaw_modes", "top_k_retry_success", "top_k_all_retries"):
            assert key in row and np.isfinite(row[key])
        assert 0.0 <= row["top_k_all_retries"] <= row["top_k_retry_success"] <= 1.0
        # success rates of 32 samples and of 4 x 2 re-tries: multiples of 1/32 and 1/8
        assert row["success_rate"] * 32 == pytest.approx(round(row["success_rate"] * 32))
        assert row["top_k_retry_success"] * 8 == pytest.approx(round(row["top_k_retry_success"] * 8))
    header = (root / "full" / "results.csv").read_text().splitlines()[0].split(",")
    assert header[:2] == ["config", "seed"] and "top_k_retry_success" in header and "num_yaw_modes" in header


def test_export_is_a_train_work_directory(runs, tmp_path):
    out = sweep_script.export_config(str(runs["root"] / "full"), 1, str(tmp_path / "seed1"), log=lambda s: None)
    cfg, built, state = sample_mod.load_run(out)
    assert cfg.seed == 1 and cfg.target == "grasp3" and int(state.epoch) == 8
    assert json.loads((tmp_path / "seed1" / "config.json").read_text()) == cfg.identity()
    one = jax.tree.map(lambda x: x[1], runs["full"])
    for x, y in zip(_leaves(one), _leaves(state)):
        np.testing.assert_array_equal(x, y)
    with pytest.raises(configs.ConfigError, match="exists; nothing overwritten"):
        sweep_script.export_config(str(runs["root"] / "full"), 1, out, log=lambda s: None)
    with pytest.raises(configs.ConfigError, match=r"configuration index in 0\.\.1, got 2"):
        sweep_script.export_config(str(runs["root"] / "full"), 2, str(tmp_path / "x"), log=lambda s: None)
    with pytest.raises(ckpt.CheckpointError, match="no sweep"):
        sweep_script.export_config(str(tmp_path), 0, str(tmp_path / "y"), log=lambda s: None)
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


def test_budget_predicts_chunks_compiles_and_saves():
    b = sweep_script._Budget(deadline=100.0)
    b.chunk(10, 30.0)  # the first chunk: compile + 10 epochs
    assert b.predict(10) == 30.0 and b.predict(20) == 60.0  # before any warm chunk: the cold rate
    b.chunk(10, 5.0)  # warm: 0.5 s per epoch, so the compile was 25 s
    assert b.seconds_per_epoch() == 0.5
    assert b.predict(10) == 5.0 and b.predict(4) == pytest.approx(2.0 + 25.0)  # a new length compiles
    b.saved(3.0)
    assert not b.should_stop(10, now=88.0)  # 88 + 5 + 2 * 3 = 99
    assert b.should_stop(10, now=90.0)
    assert b.should_stop(4, now=70.0) and not b.should_stop(4, now=66.0)
    assert not sweep_script._Budget(None).should_stop(10, now=1e9)


def test_init_from_goes_on_from_another_sweep_with_new_hyperparameters(runs, tmp_path):
    src = str(runs["root"] / "src")
    beta = configs.build(CFG).hyper.beta
    kw = dict(KW, top_k=0, seeds=[1])  # 2 configurations, as the source: its compiled chunks serve
    # seed 1 x (beta unchanged, beta 0): the unchanged one must follow the uninterrupted run bitwise
    _, late = sweep_script.sweep(CFG, str(tmp_path / "late"), axes={"beta": [float(beta), 0.0]}, init_from=src, **kw)
    record = json.loads((tmp_path / "late" / "sweep.json").read_text())
    assert record["init_from"] == src and record["init_epoch"] == 4
    assert record["grid"] == [{"seed": 1, "beta": float(beta)}, {"seed": 1, "beta": 0.0}]
    same = jax.tree.map(lambda x: x[0], late)
    for x, y in zip(_leaves(same), _leaves(jax.tree.map(lambda x: x[1], runs["full"]))):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(late.hyper.beta, [beta, 0.0])
    np.testing.assert_array_equal(late.epoch, [8, 8])
    np.testing.assert_array_equal(late.num_evaluations, [8 * 16] * 2)  # the source's counters go on
    changed = [not np.array_equal(x[0], x[1]) for x in jax.tree.leaves(late.flow_params)]
    assert any(changed)  # beta 0 took another path from the same state and key
    metrics = read_jsonl(str(tmp_path / "late" / "metrics.jsonl"))
    assert min(r["epoch"] for r in metrics) == 6  # the first chunk after the source's epoch 4
    # the new directory holds a sweep of its own: export works on it
    out = sweep_script.export_config(str(tmp_path / "late"), 1, str(tmp_path / "one"), log=lambda s: None)
    cfg, _, state = sample_mod.load_run(out)
    assert cfg.beta == 0.0 and int(state.epoch) == 8


def test_init_from_refuses_bad_sources_and_writes_nothing(runs, tmp_path):
    src = str(runs["root"] / "src")
    kw = dict(KW, top_k=0)
    with pytest.raises(configs.ConfigError, match=r"--epochs=4 must exceed the epoch 4 of --init_from"):
        sweep_script.sweep(CFG.replace(epochs=4), str(tmp_path / "a"), init_from=src, **kw)
    with pytest.raises(configs.ConfigError, match=r"no configuration there matches configuration 1 \(seed=5\)"):
        sweep_script.sweep(CFG, str(tmp_path / "b"), init_from=src, **dict(kw, seeds=[0, 5]))
    with pytest.raises(ckpt.CheckpointError, match="no sweep there"):
        sweep_script.sweep(CFG, str(tmp_path / "c"), init_from=str(tmp_path), **kw)
    with pytest.raises(configs.ConfigError, match="is the work directory itself"):
        sweep_script.sweep(CFG, src, init_from=src, **kw)
    for name in "abc":
        assert not (tmp_path / name).exists()
    assert ckpt.latest_step(src) == 4
