"""benchmarks/sweep.py, sensitivity.py, gmm_rot.py, conditional_mle.py, grasp_pose.py, grasp_rankings.py and surrogate_fit.py: bad flags are one-line errors (exit 2; an unreadable policy exits 1), before any work.

The command lines of each script run in one interpreter (tests/cli_driver.py), each exactly as
its own command line would."""

import os

import pytest

from tests.cli_driver import drive

CASES = [
    ("benchmarks.sweep", ["--epochs=-3"], "sweep.py: error: --epochs must be a positive integer, got -3"),
    ("benchmarks.sweep", ["--batch=0"], "sweep.py: error: --batch must be a positive integer, got 0"),
    ("benchmarks.sweep", ["--seeds=0"], "sweep.py: error: --seeds must be a positive integer, got 0"),
    ("benchmarks.sensitivity", ["--epochs=0"], "sensitivity.py: error: --epochs must be a positive integer, got 0"),
    ("benchmarks.gmm_rot", ["--cond_curriculum=abc"], "gmm_rot.py: error: --cond_curriculum must be w0,epochs, got 'abc'"),
    ("benchmarks.gmm_rot", ["--cond_curriculum=2,300"], "gmm_rot.py: error: --context_curriculum must be w0,epochs "
     "with w0 in [0, 1] and epochs > 0, got (2.0, 300.0)"),
    ("benchmarks.gmm_rot", ["--cond_without_curriculum"],
     "gmm_rot.py: error: --cond_without_curriculum needs --cond_curriculum"),
    ("benchmarks.conditional_mle", ["--encodings=x"], "conditional_mle.py: error: --encodings must be integers >= 0, got 'x'"),
    ("benchmarks.conditional_mle", ["--encodings=0,-1"],
     "conditional_mle.py: error: --encodings must be integers >= 0, got '0,-1'"),
    ("benchmarks.conditional_mle", ["--steps=0"], "conditional_mle.py: error: --steps must be >= 1, got 0"),
    ("benchmarks.gmm_rot", ["--cond_without_encoding"],
     "gmm_rot.py: error: --cond_without_encoding needs --cond_context_encoding or --cond_surrogate_encoding >= 1"),
    ("benchmarks.gmm_rot", ["--cond_context_encoding=-1"],
     "gmm_rot.py: error: --context_encoding must be an integer >= 0, got -1"),
    ("benchmarks.gmm_rot", ["--quick", "--quick_buffer=0"], "gmm_rot.py: error: --quick_buffer must be >= 1, got 0"),
    ("benchmarks.gmm_rot", ["--quick", "--cond_reference", "--cond_buffer=2048"],
     "gmm_rot.py: error: --cond_reference needs one of --quick_buffer, --cond_radius, --cond_beta, --cond_beta_ramp, "
     "--cond_flow_steps, --cond_alpha_end, --cond_flow_lr_decay away from its default"),
    ("benchmarks.gmm_rot", ["--cond_beta_ramp=0.1"], "gmm_rot.py: error: --beta_ramp must be f0,length with f0 in (0, 1] "
     "and length > 0, got (0.1,)"),
    ("benchmarks.gmm_rot", ["--cond_beta_ramp=x,3"], "gmm_rot.py: error: --cond_beta_ramp must be f0,length, got 'x,3'"),
    ("benchmarks.gmm_rot", ["--cond_flow_steps=0"], "gmm_rot.py: error: --flow_steps must be a positive integer, got 0"),
    ("benchmarks.gmm_rot", ["--cond_flow_lr_decay=1,2"], "gmm_rot.py: error: --flow_lr_decay must be start,length,factor "
     "with start >= 0, length > 0 and factor in (0, 1], got (1.0, 2.0)"),
    ("benchmarks.grasp_pose", ["--epochs=0"], "grasp_pose.py: error: --epochs must be >= 1, got 0"),
    ("benchmarks.grasp_pose", ["--seeds=a"], "grasp_pose.py: error: --seeds and --surrogate must be comma-separated "
     "integers, got 'a' and '128,128'"),
    ("benchmarks.grasp_pose", ["--top_k=600"], "grasp_pose.py: error: --top_k must be at most --recheck_samples=500, "
     "got 600"),
    ("benchmarks.grasp_pose", ["--baseline_contexts=101"], "grasp_pose.py: error: --baseline_contexts must be in 0..100 "
     "(the held-out poses), got 101"),
    ("benchmarks.grasp_pose", ["--flow_lr_decay=1,x"], "grasp_pose.py: error: --flow_lr_decay must be "
     "start,length,factor, got '1,x'"),
    ("benchmarks.grasp_pose", ["--target_kwargs=reward_l"], "grasp_pose.py: error: --target_kwargs must be key=value "
     "pairs, got 'reward_l'"),
    ("benchmarks.grasp_pose", ["--context_encoding=-1"], "grasp_pose.py: error: --context_encoding must be an "
     "integer >= 0, got -1"),
    ("benchmarks.grasp_pose", ["--smoothed_ranking=-1"], "grasp_pose.py: error: --smoothed_ranking must be >= 0 "
     "(0: off), got -1"),
    ("benchmarks.grasp_pose", ["--oracle_poses=101"], "grasp_pose.py: error: --oracle_poses must be in 0..100 "
     "(the held-out poses), got 101"),
    ("benchmarks.grasp_pose", ["--batch=7", "--buffer=0"], "grasp_pose.py: error: --buffer_size must be a positive "
     "integer, got 0"),
    ("benchmarks.grasp_rankings", ["--top_k=0"], "grasp_rankings.py: error: --top_k must be a positive integer, got 0"),
    ("benchmarks.grasp_rankings", ["--policies=,"], "grasp_rankings.py: error: --policies must name at least one policy"),
    ("benchmarks.grasp_rankings", ["--retry_seeds=1,a"], "grasp_rankings.py: error: --retry_seeds must be "
     "comma-separated integers, got '1,a'"),
    ("benchmarks.grasp_rankings", ["--num_samples=10"], "grasp_rankings.py: error: --top_k must be at most "
     "--num_samples=10, got 25"),
    ("benchmarks.grasp_rankings", ["--policies=/nonexistent/run"], "grasp_rankings.py: error: no run directory "
     "/nonexistent/run", 1),  # an unreadable policy exits 1, as in experiments.sample
    ("benchmarks.surrogate_fit", ["--epochs=0"], "surrogate_fit.py: error: --epochs must be a positive integer, got 0"),
    ("benchmarks.surrogate_fit", ["--std=1,x"], "surrogate_fit.py: error: --std must be comma-separated numbers, got '1,x'"),
    ("benchmarks.surrogate_fit", ["--target=gmm", "--target_kwargs=", "--mean=0,0,0"],
     "surrogate_fit.py: error: --mean has 3 values for a 2-dimensional target"),
]


@pytest.fixture(scope="module")
def results():
    """(exit code, stdout, stderr) of every case, one driver process per script."""
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    out = {}
    for module in dict.fromkeys(m for m, *_ in CASES):
        picked = [i for i, (m, *_) in enumerate(CASES) if m == module]
        out.update(zip(picked, drive(module, [CASES[i][1] for i in picked], env, timeout=240)))
    return out


@pytest.mark.parametrize("case", range(len(CASES)), ids=[f"{m.split('.')[-1]} {' '.join(a)}" for m, a, *_ in CASES])
def test_bad_flags_are_one_line_errors(case, results):
    _, _, message, *expected = CASES[case]
    code, _, err = results[case]
    assert code == (expected[0] if expected else 2)
    assert err.strip().splitlines()[-1] == message
    assert "Traceback" not in err
