"""benchmarks/results_analytic.py: its experiment table and one tiny group end to end.

The GPU runs of the analytic results use this script at the thesis budget; these tests make sure the
table builds (every target, flow, config, hyperparameter and grid axis of every group and
variant) and that a group writes its JSON and table, without paying for the real budget.
"""

import dataclasses
import json
import os

import numpy as np
import pytest

from benchmarks import results_analytic as ra
from flowps_jax.train import Hyper
from tests.cli_driver import drive


@pytest.mark.parametrize("name", list(ra.EXPERIMENTS))
def test_every_group_and_variant_builds(name):
    exp = ra.EXPERIMENTS[name]
    assert set(exp.axes) <= set(Hyper._fields)
    assert exp.variants and len({v.name for v in exp.variants}) == len(exp.variants)
    for v in exp.variants:
        _, _, config, _, grid = ra.build_program(exp, v, batch=64, seeds=exp.seeds, time_scale=0.1)
        assert config.batch_size == (64 // config.inner_iters if v.split_batch else 64)
        assert grid.size == len(exp.seeds) * int(np.prod([len(vs) for vs in exp.axes.values()] or [1])) * len(
            exp.zipped or [None])


def test_scaling_touches_only_epoch_counts():
    assert ra._scaled(dict(decay_epochs=4000.0, beta=5.0, alpha_start=0.9), 0.25) == dict(
        decay_epochs=1000.0, beta=5.0, alpha_start=0.9)


def test_tiny_group_writes_rows_curves_and_table(tmp_path, monkeypatch):
    tiny = dataclasses.replace(
        ra.EXPERIMENTS["gmm"], flow=dict(kind="affine", num_layers=2, hidden=8),
        config=dict(inner_iters=2, buffer_size=16, surrogate_hidden=(8,), unscale=True),
        hyper=dict(alpha_start=0.9, alpha_end=0.5, decay_epochs=10.0, beta=1.0),
        axes=dict(beta=[0.5, 1.0]), epochs=20, seeds=(0, 1))
    monkeypatch.setitem(ra.EXPERIMENTS, "gmm", tiny)
    lines = []
    result = ra.run_group("gmm", time_scale=1.0, batch=32, seeds=None, eval_every=10, eval_samples=64,
                          out_dir=str(tmp_path), pretrain_steps=0, variants=["tempered_weights"],
                          log=lines.append)
    assert sorted(f.name for f in tmp_path.iterdir()) == ["gmm-tempered_weights.json"]
    saved = json.loads((tmp_path / "gmm-tempered_weights.json").read_text())
    assert saved["rows"] == result["rows"]
    assert [p["variant"] for p in saved["programs"]] == ["tempered_weights"]
    assert saved["epochs"] == 20 and saved["batch"] == 32
    rows = saved["rows"]
    assert sorted((r["seed"], r["beta"]) for r in rows) == [(0, 0.5), (0, 1.0), (1, 0.5), (1, 1.0)]
    for r in rows:
        assert r["epoch"] == 20 and r["reward_evaluations"] == 20 * 32
        assert 0.0 <= r["coverage"] <= 1.0 and 0.0 <= r["precision"] <= 1.0
        # both coverages recompute from the recorded counts of the 64 evaluation samples
        counts = np.asarray(r["assignment_counts"])
        assert counts.shape == (6,) and counts.sum() == pytest.approx(64 * r["precision"], abs=1e-4)
        assert r["coverage"] == pytest.approx(np.mean(counts >= 64 / 12), abs=1e-7)
        hits = np.mean(counts >= counts.sum() / 12) if counts.sum() else 0.0
        assert r["coverage_of_hits"] == pytest.approx(hits, abs=1e-7)
    assert [c["epoch"] for c in saved["programs"][0]["curves"]] == [10, 20]
    table = [ln for ln in "\n".join(lines).splitlines() if ln.startswith("| tempered_weights")]
    assert len(table) == 4


BAD_FLAGS = [
    (["--experiments=nope"], "unknown group"),
    (["--experiments=tuning,nope"], "unknown group"),
    (["--experiments=gmm", "--variants=nope"], "unknown variant"),
    (["--experiments=gmm", "--time_scale=0"], "time_scale > 0"),
    (["--experiments=gmm", "--seeds=a"], "--seeds must be integers"),
    (["--experiments=gmm", "--batch=0"], "batch >= 1"),
    (["--experiments=gmm", "--eval_every=0"], "eval_every >= 1"),
    (["--experiments=gmm", "--eval_samples=-1"], "eval_samples >= 1"),
    (["--experiments=gmm", "--pretrain_steps=-1"], "pretrain_steps >= 0"),
]


@pytest.fixture(scope="module")
def bad_flag_runs(tmp_path_factory):
    """Every command line of BAD_FLAGS, each with an empty --out_dir of its own, in one interpreter."""
    dirs = [tmp_path_factory.mktemp("bad_flags") for _ in BAD_FLAGS]
    results = drive("benchmarks.results_analytic", [[*args, f"--out_dir={d}"] for (args, _), d in zip(BAD_FLAGS, dirs)],
                    env={**os.environ, "JAX_PLATFORMS": "cpu"})
    return list(zip(results, dirs))


@pytest.mark.parametrize("case", range(len(BAD_FLAGS)), ids=[" ".join(a) for a, _ in BAD_FLAGS])
def test_bad_flags_are_one_line_errors(case, bad_flag_runs):
    args, message = BAD_FLAGS[case]
    (code, _, err), out_dir = bad_flag_runs[case]
    assert code == 2, (args, code, err[-2000:])
    assert message in err.strip().splitlines()[-1]
    assert list(out_dir.iterdir()) == []
