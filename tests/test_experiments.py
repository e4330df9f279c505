"""experiments/train.py and sample.py: outputs, kill-and-resume determinism, bad input.

The command-line tests run the scripts as subprocesses with tiny sizes. They share one
persistent JAX compilation cache (a temporary directory), so only the first run pays
for compiling the trainer; the cached executables are the very programs a fresh
compile produces, so the determinism check is not weakened by it. train.py's command lines
after the two runs (the resume of the killed run, then the bad inputs) share one interpreter
(tests/cli_driver.py), each run exactly as its command line would.
"""

import json
import os
import shutil
import signal
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments import configs, sample as sample_mod
from experiments import train as train_mod
from flowps_jax import checkpoint as ckpt
from flowps_jax import plotting
from tests.cli_driver import drive

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

TINY_FLAGS = ["--flow=affine", "--num_layers=2", "--hidden=8", "--surrogate_hidden=8", "--batch=32",
              "--inner_iters=2", "--buffer_size=16", "--decay_epochs=20", "--eval_samples=64", "--plot_samples=64",
              "--pretrain_steps=0", "--progress=false"]
# 10 chunks of 5 epochs and 5 checkpoints: a kill right after the first one lands mid-run
# (four more saves, the final evaluation and the figures are still to come)
RUN_FLAGS = TINY_FLAGS + ["--epochs=50", "--chunk=5", "--checkpoint_every=10"]


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    cache = tmp_path_factory.getbasetemp() / "flowps_jax_cache"  # shared with tests/test_sweep.py
    cache.mkdir(exist_ok=True)
    e = dict(os.environ)
    e.update(PYTHONPATH=ROOT + os.pathsep + e.get("PYTHONPATH", ""), JAX_PLATFORMS="cpu",
             JAX_COMPILATION_CACHE_DIR=str(cache), JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
             JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0")
    return e


def _cli(script, args, env, **kw):
    return subprocess.run([sys.executable, "-m", f"experiments.{script}", *args], cwd=ROOT, env=env,
                          capture_output=True, text=True, **kw)


def _last_line(text: str) -> str:
    lines = [ln for ln in text.strip().splitlines() if ln.strip()]
    return lines[-1] if lines else ""


@pytest.fixture(scope="module")
def baseline(tmp_path_factory, env):
    """An uninterrupted run of RUN_FLAGS (it also fills the compilation cache)."""
    workdir = tmp_path_factory.mktemp("baseline") / "run"
    res = _cli("train", RUN_FLAGS + [f"--workdir={workdir}"], env, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    return workdir


def _final_state(workdir):
    cfg = configs.from_dict(ckpt.restore_config(workdir))
    built = configs.build(cfg)
    abstract = jax.eval_shape(built.trainer.init, jax.random.key(cfg.seed), built.hyper)
    with ckpt.Checkpointer(workdir, read_only=True) as c:
        state, _ = c.restore(abstract)
    return state


def _without_wall(records):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in records]


def test_outputs_of_a_run(baseline):
    cfg = json.loads((baseline / "config.json").read_text())
    assert cfg["batch"] == 32 and cfg["flow"] == "affine" and "epochs" not in cfg
    records = train_mod.read_jsonl(str(baseline / "metrics.jsonl"))
    assert [r["epoch"] for r in records] == list(range(5, 51, 5))
    assert {"reward_mean", "loss", "alpha", "buffer_fill"} <= set(records[0])
    final = json.loads((baseline / "metrics.json").read_text())
    assert final["epoch"] == 50 and final["num_evaluations"] == 50 * 32
    assert {"coverage", "precision", "emc", "mmd2", "forward_kl"} <= set(final)
    assert ckpt.latest_step(baseline) == 50
    for name in ("policy.png", "curves.png"):
        assert (baseline / name).stat().st_size > 10_000


@pytest.fixture(scope="module")
def killed(tmp_path_factory, env):
    """A run of RUN_FLAGS killed (SIGKILL) right after its first checkpoint."""
    workdir = tmp_path_factory.mktemp("killed") / "run"
    cmd = [sys.executable, "-m", "experiments.train", *RUN_FLAGS, f"--workdir={workdir}"]
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    first = workdir / "checkpoints" / "10"
    deadline = time.time() + 300
    while not first.is_dir() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == -signal.SIGKILL, err[-3000:]
    step = ckpt.latest_step(workdir)
    assert step is not None and step < 50, f"the kill came too late (step {step})"
    assert not (workdir / "metrics.json").exists()
    return workdir


def _snapshot(path):
    return {p: (os.path.getsize(p), os.path.getmtime(p)) for p in
            (os.path.join(d, f) for d, _, fs in os.walk(path) for f in fs)}


@pytest.fixture(scope="module")
def train_lines(baseline, killed, tmp_path_factory, env):
    """train.py's command lines after the runs, all in one interpreter (tests/cli_driver.py), each
    exactly as its command line: first the resume of the killed run, then the bad inputs (on
    copies of the baseline: another configuration, a corrupt checkpoint, a complete run)."""
    tmp_path = tmp_path_factory.mktemp("bad_input")
    other = tmp_path / "other"
    shutil.copytree(baseline, other)
    corrupt = tmp_path / "corrupt"
    shutil.copytree(baseline, corrupt)
    for d, _, files in os.walk(corrupt / "checkpoints" / "50" / "state"):
        for f in files:
            if os.path.basename(d) == "d":
                with open(os.path.join(d, f), "wb") as fh:
                    fh.write(b"garbage")
    done = tmp_path / "done"
    shutil.copytree(baseline, done)
    before, before_done = _snapshot(other), _snapshot(done)
    cases = [
        (["--target=nope", f"--workdir={tmp_path / 'a'}"], 2, "unknown target 'nope'"),
        (["--flow=nope", f"--workdir={tmp_path / 'b'}"], 2, "unknown flow 'nope'"),
        (["--batch=0", f"--workdir={tmp_path / 'c'}"], 2, "--batch must be a positive integer, got 0"),
        (["--box_low=0,0,0", "--box_high=1,1,1", f"--workdir={tmp_path / 'd'}"], 2,
         "the box has 3 dimensions but target 'gmm' has 2"),
        (RUN_FLAGS + ["--beta=2", f"--workdir={other}"], 1,
         "holds a run of another configuration: beta=20.0 there, 2.0 requested"),
        (RUN_FLAGS + ["--epochs=70", f"--workdir={corrupt}"], 1, "state of checkpoint"),
        (RUN_FLAGS + [f"--workdir={done}"], 0, None),  # a complete run: no error, nothing rewritten
    ]
    results = drive("experiments.train", [RUN_FLAGS + [f"--workdir={killed}"]] + [c[0] for c in cases], env,
                    timeout=900)
    return dict(resume=results[0], cases=cases, results=results[1:], tmp_path=tmp_path, other=other,
                corrupt=corrupt, done=done, before=before, before_done=before_done)


def test_killed_and_resumed_run_equals_uninterrupted(baseline, killed, train_lines):
    workdir = killed
    code, out, err = train_lines["resume"]
    assert code == 0, err[-3000:]
    assert "resuming" in out

    a, b = _final_state(baseline), _final_state(workdir)
    leaves_a, leaves_b = jax.tree.leaves(a), jax.tree.leaves(b)
    assert len(leaves_a) == len(leaves_b)
    for x, y in zip(leaves_a, leaves_b):
        if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            x, y = jax.random.key_data(x), jax.random.key_data(y)
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    fa = json.loads((baseline / "metrics.json").read_text())
    fb = json.loads((workdir / "metrics.json").read_text())
    fa.pop("wall_s"), fb.pop("wall_s")
    assert fa == fb
    assert _without_wall(train_mod.read_jsonl(str(baseline / "metrics.jsonl"))) == _without_wall(
        train_mod.read_jsonl(str(workdir / "metrics.jsonl")))


def test_bad_input_is_a_one_line_error_and_writes_nothing(baseline, train_lines, tmp_path, env):
    t = train_lines
    results = t["results"]
    for (args, code, message), (got, out, err) in zip(t["cases"], results):
        assert got == code, (args, got, err[-2000:])
        if message is not None:
            last = _last_line(err)
            assert last.startswith("train.py: error: ") and message in last, (args, last)
    assert "is complete at epoch 50" in results[-1][1]
    for name in ("a", "b", "c", "d"):
        assert not (t["tmp_path"] / name).exists()
    assert _snapshot(t["other"]) == t["before"] and _snapshot(t["done"]) == t["before_done"]
    assert ckpt.latest_step(t["corrupt"]) == 50 and not (t["corrupt"] / "checkpoints" / "70").exists()

    # the real command line of sample.py, on a directory without a checkpoint
    empty = tmp_path / "empty"
    empty.mkdir()
    res = _cli("sample", [f"--workdir={empty}"], env, timeout=300)
    assert res.returncode == 1 and _last_line(res.stderr).startswith("sample.py: error: no checkpoint directory")
    assert os.listdir(empty) == []
    with pytest.raises(configs.ConfigError, match="--num_samples must be a positive integer"):
        sample_mod.sample(str(baseline), num_samples=0)
    with pytest.raises(configs.ConfigError, match="--top_k needs --reevaluate"):
        sample_mod.sample(str(baseline), num_samples=8, top_k=2)
    with pytest.raises(configs.ConfigError, match="--retry_by_dim needs --top_k"):
        sample_mod.sample(str(baseline), num_samples=8, reevaluate=True, retry_by_dim=True)
    with pytest.raises(configs.ConfigError, match="--smoothed_ranking needs --top_k"):
        sample_mod.sample(str(baseline), num_samples=8, reevaluate=True, smoothed_ranking=4)
    with pytest.raises(configs.ConfigError, match="--smoothed_ranking must be an integer >= 0, got -1"):
        sample_mod.sample(str(baseline), num_samples=8, reevaluate=True, top_k=2, smoothed_ranking=-1)


def test_sample_from_a_run(baseline, tmp_path):
    out = tmp_path / "s" / "samples.npz"
    arrays = sample_mod.sample(str(baseline), num_samples=64, out=str(out), reevaluate=True, top_k=4,
                               log=lambda s: None)
    data = dict(np.load(out))
    assert set(data) >= {"x", "log_prob", "surrogate", "reward", "top_surrogate_idx", "top_debiased_idx"}
    assert data["x"].shape == (64, 2) and data["log_prob"].shape == (64,) and data["surrogate"].shape == (64,)
    assert "success" not in data  # gmm has no success criterion
    # the true reward of gmm is the mixture's log-density: check it against float64 numpy
    target = configs.build(configs.from_dict(ckpt.restore_config(baseline))).target
    x = data["x"].astype(np.float64)
    means, covs = target.info["means"].astype(np.float64), target.info["covs"].astype(np.float64)
    d = x[:, None, :] - means[None]
    maha = np.einsum("nki,kij,nkj->nk", d, np.linalg.inv(covs), d)
    logn = -0.5 * maha - np.log(2 * np.pi) - 0.5 * np.log(np.linalg.det(covs))[None]
    ref = np.log(np.mean(np.exp(logn), axis=1))
    np.testing.assert_allclose(data["reward"], ref, rtol=1e-4, atol=1e-3)
    np.testing.assert_array_equal(data["top_surrogate_idx"], np.argsort(-data["surrogate"], kind="stable")[:4])
    assert np.all(np.isfinite(data["log_prob"])) and np.all(np.isfinite(data["surrogate"]))
    assert (out.parent / "ranking.md").exists() and (out.parent / "samples.png").exists()
    np.testing.assert_array_equal(arrays["x"], data["x"])


def test_chunks_never_cross_a_checkpoint():
    sizes = list(train_mod._chunk_sizes(0, 23, 4, 10))
    assert [n for n, _ in sizes] == [4, 4, 2, 4, 4, 2, 3]
    assert [b for _, b in sizes] == [False, False, True, False, False, True, True]
    assert [n for n, _ in train_mod._chunk_sizes(10, 23, 4, 10)] == [4, 4, 2, 3]


def test_config_validation_and_flags():
    from absl import flags

    fv = flags.FlagValues()
    configs.define_flags(fv)
    fv(["prog", "--target=planar", "--target_kwargs=n_links=7,prior=True", "--surrogate_hidden=32,16",
        "--box_low=-1,-1,-1,-1,-1,-1,-1", "--box_high=1,1,1,1,1,1,1", "--beta=10", "--tempered_weights",
        "--flow_lr_decay=100,50,0.1", "--reward_temperature=1e4,0,300", "--context_curriculum=0.02,300",
        "--beta_ramp=0.1,200", "--flow_steps=4", "--scaled_weights", "--weight_groups=4", "--reward_floor_quantile=0.1",
        "--action_noise=0.01"])
    cfg = configs.from_flags(fv)
    assert configs.train_config(cfg).flow_lr_decay == (100.0, 50.0, 0.1)
    assert configs.train_config(cfg).reward_temperature == (1e4, 0.0, 300.0)
    assert configs.train_config(configs.RunConfig()).reward_temperature is None
    assert configs.train_config(cfg).context_curriculum == (0.02, 300.0)
    assert configs.train_config(configs.RunConfig()).context_curriculum is None
    assert configs.train_config(cfg).beta_ramp == (0.1, 200.0)
    assert configs.train_config(configs.RunConfig()).beta_ramp is None
    assert configs.train_config(cfg).flow_steps == 4 and configs.train_config(configs.RunConfig()).flow_steps == 1
    assert configs.train_config(cfg).weight_groups == 4 and configs.train_config(configs.RunConfig()).weight_groups == 0
    assert configs.train_config(cfg).reward_floor_quantile == pytest.approx(0.1)
    assert configs.train_config(configs.RunConfig()).reward_floor_quantile is None
    assert configs.train_config(cfg).action_noise == pytest.approx(0.01)
    assert configs.train_config(configs.RunConfig()).action_noise == 0.0
    assert configs.train_config(configs.RunConfig()).flow_lr_decay is None
    assert cfg.target_kwargs == (("n_links", 7), ("prior", True))
    assert configs.train_config(cfg).tempered_weights and not configs.train_config(configs.RunConfig()).tempered_weights
    assert configs.train_config(cfg).scaled_weights and not configs.train_config(configs.RunConfig()).scaled_weights
    assert cfg.surrogate_hidden == (32, 16) and cfg.box_low == (-1.0,) * 7 and cfg.beta == 10.0
    assert configs.from_dict(cfg.to_dict()) == cfg
    fv2 = flags.FlagValues()
    configs.define_flags(fv2)
    fv2(["prog", "--target=planar_vips", "--nounscale", "--anneal_to_posterior=1000,500", "--surrogate_inputs=batch"])
    annealed = configs.from_flags(fv2)
    assert configs.train_config(annealed).anneal_to_posterior == (1000.0, 500.0)
    assert configs.train_config(annealed).surrogate_inputs == "batch"
    assert configs.train_config(configs.RunConfig()).surrogate_inputs == "box"
    assert configs.train_config(configs.RunConfig()).anneal_to_posterior is None
    assert configs.from_dict(annealed.to_dict()) == annealed
    bad = [dict(target="x"), dict(flow="x"), dict(epochs=0), dict(hidden=-1), dict(p_c=0.5), dict(beta=-1.0),
           dict(surrogate_hidden=(0,)), dict(box_low=(0.0,)), dict(box_low=(1.0, 0.0), box_high=(0.0, 1.0)),
           dict(flow_lr_decay=(1.0, 2.0)), dict(flow_lr_decay=(1.0, 0.0, 0.5)), dict(flow_lr_decay=(1.0, 2.0, 2.0)),
           dict(flow_lr_decay=("a", 2.0, 0.5)), dict(reward_temperature=(0.5, 0.0, 10.0)), dict(beta_ramp=(0.0, 10.0)),
           dict(flow_steps=0), dict(scaled_weights=True, unscale=True), dict(weight_groups=-1), dict(weight_group_elite=8), dict(reward_floor_quantile=1.0),
           dict(reward_temperature=(10.0, 0.0)), dict(context_curriculum=(1.5, 10.0)),
           dict(context_curriculum=(0.1, 0.0)), dict(context_curriculum=(0.1,)),
           dict(anneal_to_posterior=(-1.0, 10.0)), dict(anneal_to_posterior=(0.0, 0.0)),
           dict(anneal_to_posterior=(0.0, 10.0), unscale=True),
           dict(anneal_to_posterior=(0.0, 10.0), reward_temperature=(10.0, 0.0, 5.0)), dict(surrogate_inputs="whitened"),
           dict(action_noise=-0.01), dict(action_noise=float("inf")), dict(context_encoding=-1),
           dict(context_encoding=True), dict(surrogate_context_encoding=-2)]
    for kw in bad:
        with pytest.raises(configs.ConfigError):
            configs.validate(configs.RunConfig(**kw))
    # a work directory written before a field existed resumes when the field keeps its default
    old = configs.RunConfig().to_dict()
    del old["flow_lr_decay"], old["tempered_weights"], old["reward_temperature"], old["context_curriculum"], old["beta_ramp"]
    del old["flow_steps"], old["scaled_weights"], old["weight_groups"], old["weight_group_elite"], old["reward_floor_quantile"]
    del old["anneal_to_posterior"], old["surrogate_inputs"], old["action_noise"], old["context_encoding"]
    del old["surrogate_context_encoding"]
    assert configs.saved_identity(old) == configs.RunConfig().identity()
    assert configs.saved_identity({**old, "bogus": 1})["bogus"] == 1  # unreadable: compared as stored
    with pytest.raises(configs.ConfigError, match="takes no argument"):
        configs.build(configs.RunConfig(target="gmm", target_kwargs={"n_links": 3}))
    with pytest.raises(configs.ConfigError, match="--context_encoding=3 needs a contextual target"):
        configs.build(configs.RunConfig(target="gmm", context_encoding=3))
    with pytest.raises(configs.ConfigError, match="--surrogate_context_encoding=2 needs a contextual target"):
        configs.build(configs.RunConfig(target="gmm", surrogate_context_encoding=2))
    built = configs.build(configs.RunConfig(target="gmm_rot", context_encoding=3, num_layers=2, batch=8))
    assert built.flow.context_encoding == 3  # features (cos c, sin c) -> 2 (1 + 2 * 3) = 14 inputs
    assert built.flow.init(jax.random.key(0))["coupling"]["hidden"][0]["w"].shape[1] == 2 + 14  # x (D = 2) and the 14 context features


def test_train_flags_default_to_the_main_job_and_runconfig_stays_plain():
    """train.py's flag defaults are configs.MAIN_JOB (the README main job); RunConfig's own are plain."""
    from absl import flags

    def radius(p_c):  # phi(radius) = p_c, in float64
        return float(np.sqrt(-2.0 * np.log(p_c * np.sqrt(2.0 * np.pi))))

    def parsed(*args):
        fv = flags.FlagValues()
        train_mod._define_flags(fv)
        fv(["prog", *args])
        return fv, train_mod.flags_config(fv)

    fv, cfg = parsed()
    assert cfg == configs.main_job() and fv.workdir is None and fv.progress
    assert (cfg.target, cfg.flow, cfg.num_layers, cfg.num_bins, cfg.hidden, cfg.surrogate_hidden) == (
        "gmm", "rq_spline", 8, 16, 64, (128, 128))
    assert cfg.tempered_weights and cfg.unscale and cfg.flow_lr_decay is None and cfg.pretrain_steps == 500
    assert (cfg.batch, cfg.epochs, cfg.inner_iters, cfg.buffer_size) == (500, 1000, 12, 256)
    assert (cfg.alpha_start, cfg.alpha_end, cfg.decay_epochs, cfg.beta) == (0.9, 0.5, 400.0, 20.0)
    assert radius(cfg.p_c) == pytest.approx(0.01, rel=1e-6)
    # the checkpoints fall on the run's end: resuming a main job finds its last epoch saved
    assert cfg.epochs % cfg.checkpoint_every == 0 and cfg.checkpoint_every % cfg.chunk == 0
    # a flag still overrides the main job, and RunConfig's plain defaults (presets, benchmarks) are untouched
    assert parsed("--beta=1", "--notempered_weights", "--num_layers=4")[1] == configs.main_job(
        beta=1.0, tempered_weights=False, num_layers=4)
    plain = configs.RunConfig()
    assert (plain.num_layers, plain.num_bins, plain.surrogate_hidden, plain.tempered_weights, plain.unscale,
            plain.beta, plain.batch, plain.epochs, plain.decay_epochs) == (4, 8, (64, 64), False, False, 1.0, 2000,
                                                                        2500, 1500.0)
    assert radius(plain.p_c) == pytest.approx(0.05, rel=1e-6)
    # --nomain_job: the plain defaults, under the flags given
    assert parsed("--nomain_job")[1] == configs.validate(plain)
    assert parsed("--nomain_job", "--beta=3", "--num_layers=6")[1] == configs.validate(
        plain.replace(beta=3.0, num_layers=6))
    # another target starts from the plain defaults unless --main_job asks for the main job's values
    assert parsed("--target=sparse_gmm")[1] == configs.validate(plain.replace(target="sparse_gmm"))
    assert parsed("--target=sparse_gmm", "--main_job")[1] == configs.main_job(target="sparse_gmm")
    assert parsed("--target=gmm")[1] == configs.main_job()
    with pytest.raises(configs.ConfigError, match="--beta=-1 must be >= 0"):
        configs.main_job(beta=-1.0)


def test_success_of_planar_matches_numpy_kinematics():
    import envs

    target = envs.make_target("planar", n_links=3)
    x = np.random.default_rng(0).uniform(-np.pi, np.pi, size=(500, 3)).astype(np.float32)
    got = np.asarray(jax.jit(sample_mod.success_fn(target))(jnp.asarray(x)))
    tip = plotting.planar_joint_positions(x, total_length=3.0)[:, -1]
    want = np.linalg.norm(tip - np.array([2.0, 0.0]), axis=-1) < 0.3
    close = np.abs(np.linalg.norm(tip - np.array([2.0, 0.0]), axis=-1) - 0.3) < 1e-5
    np.testing.assert_array_equal(got[~close], want[~close])
    assert want.any() and not want.all()


def test_smoothed_scores_against_closed_forms():
    """The surrogate smoothed over the re-try noise: E[f(clip(x + ε))], ε ~ N(0, (noise·w)²) per dimension."""
    low, high = np.array([-10.0, -20.0, 0.0], np.float32), np.array([10.0, 20.0, 1.0], np.float32)
    sd = 0.01 * (high - low)
    m = np.array([0.5, -1.0, 0.5], np.float32)
    calls = []

    def quad(x):  # f(x) = -|x - m|^2: E f(x + ε) = f(x) - Σ sd², where the box does not clip
        calls.append(x.shape)
        return -jnp.sum((x - m) ** 2, axis=-1)

    x = np.stack([m, m + np.array([1.0, 2.0, 0.0], np.float32)])
    got = sample_mod.smoothed_scores(quad, x, low, high, noise=0.01, copies=4000, seed=3)
    want = -np.sum((x[:, :2] - m[:2]) ** 2, axis=-1) - np.sum(sd[:2] ** 2)  # x2 = 0.5: 50 sd from its bounds
    want = want - sd[2] ** 2
    np.testing.assert_allclose(got, want, rtol=0.03)
    assert calls == [(2, 3)] * 4000  # one call per copy, one shape
    # at the upper bound the box clips: E[x0 + min(ε0, 0)] = high0 - sd0 / sqrt(2π)
    edge = np.array([[10.0, 0.0, 0.5]], np.float32)
    got = sample_mod.smoothed_scores(lambda y: y[:, 0], edge, low, high, noise=0.01, copies=20000, seed=0)
    np.testing.assert_allclose(got, 10.0 - sd[0] / np.sqrt(2 * np.pi), atol=0.003)
    # no noise: the surrogate itself; the same seed: the same draws
    np.testing.assert_allclose(sample_mod.smoothed_scores(quad, x, low, high, noise=0.0, copies=3, seed=0),
                               np.asarray(quad(x)), rtol=1e-6)
    a = sample_mod.smoothed_scores(quad, x, low, high, noise=0.01, copies=5, seed=1)
    np.testing.assert_array_equal(a, sample_mod.smoothed_scores(quad, x, low, high, noise=0.01, copies=5, seed=1))
    assert not np.array_equal(a, sample_mod.smoothed_scores(quad, x, low, high, noise=0.01, copies=5, seed=2))


def test_oracle_choice_picks_the_samples_surest_under_the_retry_noise():
    """The oracle re-tries each successful sample and keeps the k with the most successes: with
    success = x0 > 0 and noise sd 0.1 (0.05 x the box width 2), a sample at x0 = 0.9 always
    survives its re-tries, one at 0.05 about Φ(0.5) = 69% of them, one at -0.5 is never chosen."""
    low, high = np.array([-1.0, -1.0], np.float32), np.array([1.0, 1.0], np.float32)
    success = lambda y: np.asarray(y)[:, 0] > 0  # noqa: E731
    x = np.array([[0.05, 0.0], [-0.5, 0.0], [0.9, 0.3], [0.06, -0.2], [0.8, 0.0]], np.float32)
    ok = success(x)
    top, rate = sample_mod.oracle_choice(success, x, ok, low, high, top_k=2, retries=400, noise=0.05, seed=0,
                                         batch=64)
    assert sorted(top.tolist()) == [2, 4]  # the two far from the edge
    assert rate.shape == (4,)  # the four successes, in index order 0, 2, 3, 4
    np.testing.assert_allclose(rate[[1, 3]], 1.0)
    np.testing.assert_allclose(rate[[0, 2]], [0.691, 0.726], atol=0.06)  # Φ(0.5), Φ(0.6)
    top3, _ = sample_mod.oracle_choice(success, x, ok, low, high, top_k=3, retries=400, noise=0.05, seed=0, batch=64)
    assert top3[:2].tolist() == top.tolist() and top3[2] in (0, 3)
    none, rate0 = sample_mod.oracle_choice(success, x, np.zeros(5, bool), low, high, top_k=2, retries=4,
                                           noise=0.05, seed=0, batch=64)
    assert none.shape == (0,) and rate0.shape == (0,)


def test_importance_ranking():
    reward = np.array([0.0, 5.0, 1.0, 1.0])
    log_prob = np.array([0.0, 0.0, 0.0, -50.0])  # sample 3: rare under p, so heavily weighted
    order, counts, ess = sample_mod.importance_ranking(reward, log_prob, seed=0)
    w = np.exp(reward - log_prob - np.max(reward - log_prob))
    w /= w.sum()
    assert counts.sum() == 4 and counts[3] == 4 and np.isclose(ess, 1.0 / np.sum(w ** 2))
    np.testing.assert_array_equal(order, [3, 1, 2, 0])  # resampled first, then by true reward
    order, counts, _ = sample_mod.importance_ranking(np.array([3.0, 2.0, 1.0]), np.log(np.ones(3) / 3), seed=1)
    drawn = order[: np.count_nonzero(counts)]
    assert list(drawn) == sorted(drawn, key=lambda i: -[3.0, 2.0, 1.0][i])


def test_plotting_geometry_and_figures(tmp_path):
    joints = plotting.planar_joint_positions(np.array([[0.0, 0.0], [np.pi / 2, -np.pi / 2]]), total_length=3.0)
    np.testing.assert_allclose(joints[0], [[0, 0], [1.5, 0], [3, 0]], atol=1e-12)
    np.testing.assert_allclose(joints[1], [[0, 0], [0, 1.5], [1.5, 1.5]], atol=1e-12)
    values, extent = plotting.density_grid(lambda p: p[:, 0] + 10 * p[:, 1], (0, 0), (4, 2), resolution=4)
    np.testing.assert_allclose(values[0], [3.0, 4.0, 5.0, 6.0], rtol=1e-6)  # row = y (centre 0.25), column = x
    np.testing.assert_allclose(values[:, 0], [3.0, 8.0, 13.0, 18.0], rtol=1e-6)
    assert extent == (0, 4, 0, 2)
    rng = np.random.default_rng(0)
    x3 = np.stack([rng.uniform(0.5, 0.7, 500), rng.uniform(-0.1, 0.1, 500), rng.uniform(-np.pi, np.pi, 500)], 1)
    figs = [plotting.plot_yaw_slices(x3, [0.5, -0.1, -np.pi], [0.7, 0.1, np.pi], tmp_path / "yaw.png"),
            plotting.plot_training_curves([{"epoch": i, "loss": float(i)} for i in range(5)], tmp_path / "c.png"),
            plotting.plot_marginals(x3, [0.5, -0.1, -np.pi], [0.7, 0.1, np.pi], tmp_path / "m.png")]
    figs.append(plotting.plot_image_grid([[figs[0], figs[1]], [figs[2]]], tmp_path / "grid.png", row_titles=["a", "b"]))
    for f in figs:
        assert os.path.getsize(f) > 5_000
    with pytest.raises(ValueError, match="no records"):
        plotting.plot_training_curves([], tmp_path / "none.png")
    with pytest.raises(ValueError, match="2-D box"):
        plotting.density_grid(lambda p: p[:, 0], (0, 0, 0), (1, 1, 1))
