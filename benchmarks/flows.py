"""Benchmark of the flows: compile time and throughput, and compile time vs depth.

For every kind at D = 2 and D = 7 (default flow: 10 layers, width 64, 8 bins,
conditioner depth 2) with a batch of 2,000:
  * compile time (s, fastest of --repeats) of ``sample_and_log_prob`` and of the
    jitted training step value_and_grad(mean log_p) of
    ``sample_and_log_prob`` with respect to the parameters,
  * steps/s of ``sample_and_log_prob`` alone and of that training step
    (block_until_ready after the timed loop; inputs change every call).
Then the compile time of the training step against num_layers (2, 5, 10, 20) for
the affine and the quadratic-spline flow, with the layers in a ``lax.scan``
(the library's way) and fully unrolled (what a Python loop over layers compiles).

    python benchmarks/flows.py                 # full run
    python benchmarks/flows.py --quick         # 3 timed steps, depths 2 and 10
    python benchmarks/flows.py --repeats 2     # fastest of 2 compiles (noisy CPU)

The markdown tables are printed last.
"""

from __future__ import annotations

import argparse
import platform
import time

import jax
import jax.numpy as jnp

from flowps_jax.flows import FLOW_KINDS, make_flow

BATCH = 2000


def _step_fns(flow, n):
  def sample(params, key):
    return flow.sample_and_log_prob(params, key, n)

  def train_step(params, key):
    def loss(p):
      _, log_p = flow.sample_and_log_prob(p, key, n)
      return jnp.mean(log_p)
    return jax.value_and_grad(loss)(params)

  return sample, train_step


def _compile(fn, *args, repeats=1):
  """Compiled executable and the fastest of ``repeats`` lower+compile times (the
  shared CPU is noisy). JAX caches compilations of identical programs, so each
  repeat returns an extra constant, its index, making its program new."""
  best = float("inf")
  for r in range(repeats):
    def tagged(*a, _r=r):
      return fn(*a), jnp.int32(_r)
    t0 = time.perf_counter()
    compiled = jax.jit(tagged).lower(*args).compile()
    best = min(best, time.perf_counter() - t0)
  return lambda *a: compiled(*a)[0], best


def _throughput(compiled, params, iters):
  keys = jax.random.split(jax.random.key(1), iters + 2)
  jax.block_until_ready(compiled(params, keys[0]))  # warm-up
  jax.block_until_ready(compiled(params, keys[1]))
  t0 = time.perf_counter()
  for i in range(iters):
    out = compiled(params, keys[i + 2])
  jax.block_until_ready(out)
  return iters / (time.perf_counter() - t0)


def bench_kinds(dims, iters, num_layers, repeats):
  rows = []
  for dim in dims:
    for kind in FLOW_KINDS:
      flow = make_flow(kind, dim, num_layers=num_layers)
      params = jax.jit(flow.init)(jax.random.key(0))
      key = jax.random.key(2)
      sample, train_step = _step_fns(flow, BATCH)
      sample_c, sample_compile = _compile(sample, params, key, repeats=repeats)
      train_c, train_compile = _compile(train_step, params, key,
                                        repeats=repeats)
      sample_sps = _throughput(sample_c, params, iters)
      train_sps = _throughput(train_c, params, iters)
      rows.append(dict(kind=kind, dim=dim, sample_compile=sample_compile,
                       train_compile=train_compile, sample_sps=sample_sps,
                       train_sps=train_sps))
      print(f"{kind:17s} D={dim}: compile sample {sample_compile:6.2f}s "
            f"train {train_compile:6.2f}s | sample {sample_sps:8.1f}/s "
            f"train {train_sps:8.1f}/s", flush=True)
  return rows


def bench_depth(kinds, depths, repeats, unrolled=True, dim=2):
  rows = []
  variants = (("scan", 1), ("unrolled", True)) if unrolled else (("scan", 1),)
  for kind in kinds:
    for num_layers in depths:
      row = dict(kind=kind, num_layers=num_layers, unrolled=float("nan"))
      for name, unroll in variants:
        flow = make_flow(kind, dim, num_layers=num_layers, scan_unroll=unroll)
        params = jax.eval_shape(flow.init, jax.random.key(0))
        _, train_step = _step_fns(flow, BATCH)
        _, row[name] = _compile(train_step, params, jax.random.key(2),
                                repeats=repeats)
      rows.append(row)
      print(f"{kind:17s} L={num_layers:2d}: compile scan {row['scan']:6.2f}s "
            f"unrolled {row['unrolled']:6.2f}s", flush=True)
  return rows


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--quick", action="store_true",
                      help="3 timed steps, depths 2/10 only")
  parser.add_argument("--iters", type=int, default=None,
                      help="timed steps per measurement (default 20, quick 3)")
  parser.add_argument("--repeats", type=int, default=None,
                      help="compilations per compile time, the fastest is "
                      "reported (default 1)")
  parser.add_argument("--no_unrolled", action="store_true",
                      help="skip the unrolled (Python-loop) compile times")
  parser.add_argument("--num_layers", type=int, default=10)
  args = parser.parse_args()
  iters = args.iters or (3 if args.quick else 20)
  repeats = args.repeats or 1
  depths = (2, 10) if args.quick else (2, 5, 10, 20)

  dev = jax.devices()[0]
  device = f"{dev.platform}: {dev.device_kind} (jax {jax.__version__}, " \
           f"{jax.device_count()} device(s), python {platform.python_version()})"
  print("device:", device, flush=True)
  # Warm-up: the first compilation in a process pays one-time costs.
  warm = make_flow("affine", 2, num_layers=2, hidden=8)
  _compile(_step_fns(warm, 8)[1], jax.eval_shape(warm.init, jax.random.key(0)),
           jax.random.key(0))
  kind_rows = bench_kinds((2, 7), iters, args.num_layers, repeats)
  depth_rows = bench_depth(("affine", "quadratic_spline"), depths, repeats,
                           unrolled=not args.no_unrolled)

  print(f"\n### Flows, batch {BATCH}, {args.num_layers} layers, width 64, 8 bins "
        f"- {device}\n")
  print("| kind | D | compile sample (s) | compile sample+grad (s) | "
        "sample steps/s | sample+grad steps/s | sample+grad samples/s |")
  print("|---|---|---|---|---|---|---|")
  for r in kind_rows:
    print(f"| {r['kind']} | {r['dim']} | {r['sample_compile']:.2f} | "
          f"{r['train_compile']:.2f} | {r['sample_sps']:.1f} | "
          f"{r['train_sps']:.1f} | {r['train_sps'] * BATCH:,.0f} |")
  print(f"\n### Compile time (s) of sample+grad vs depth, D = 2 - {device}\n")
  print("| kind | layers | lax.scan (library) | unrolled (Python loop) |")
  print("|---|---|---|---|")
  for r in depth_rows:
    unrolled = "-" if r["unrolled"] != r["unrolled"] else f"{r['unrolled']:.2f}"
    print(f"| {r['kind']} | {r['num_layers']} | {r['scan']:.2f} | {unrolled} |")


if __name__ == "__main__":
  main()
