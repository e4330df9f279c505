"""How far from the brick's centre a successful grasp's TCP can be (plain MuJoCo, CPU).

The grasp7_pose target keeps grasp7's action box in the world frame; it holds every
successful grasp for every brick pose in the context range when no success has its TCP more
than (box half-width - 5 cm) = 5 cm from the brick's centre in x-y.  Two sets of upright
attempts at the default brick pose (the physics is the same at every pose up to the planar
motion, tests/test_grasp_pose.py):
  * ``wide``: TCP uniform in the 6 cm disc, 2-30 mm high, half of them tilted by up to
    0.5 rad, any yaw, gap 0-40 mm;
  * ``edge``: the worst case, TCP 15-60 mm off across the pads (the near pad pushes the brick
    towards the far one), up to 12 mm off along them, 4-12 mm high, gap 0-12 mm.
Prints the success rate per 5 mm ring of TCP offset and the largest offset of a success.

Usage: python benchmarks/grasp_pose_reach.py [--n=4000] [--seed=0]
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def wide(rng, n, centre):
    angle = rng.uniform(-np.pi, np.pi, n)
    r = 0.06 * np.sqrt(rng.uniform(size=n))
    xy = centre[:2] + np.stack([r * np.cos(angle), r * np.sin(angle)], 1)
    tilt = np.where(rng.uniform(size=n) < 0.5, 0.0, 0.5)[:, None]
    return np.concatenate([xy, rng.uniform(0.002, 0.03, (n, 1)),
                           rng.uniform(-1, 1, (n, 2)) * tilt, rng.uniform(-np.pi, np.pi, (n, 1)),
                           rng.uniform(0.0, 0.04, (n, 1))], 1).astype(np.float32)


def edge(rng, n, centre):
    yaw = rng.uniform(-np.pi, np.pi, n)
    across = rng.uniform(0.015, 0.06, n) * rng.choice([-1.0, 1.0], n)
    along = rng.uniform(-0.012, 0.012, n)
    # the pads close along the hand's y axis, (-sin yaw, cos yaw) in the world
    xy = (centre[:2] + across[:, None] * np.stack([-np.sin(yaw), np.cos(yaw)], 1)
          + along[:, None] * np.stack([np.cos(yaw), np.sin(yaw)], 1))
    return np.concatenate([xy, rng.uniform(0.004, 0.012, (n, 1)), np.zeros((n, 2)), yaw[:, None],
                           rng.uniform(0.0, 0.012, (n, 1))], 1).astype(np.float32)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--n", type=int, default=4000, help="attempts per set")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if args.n < 1:
        parser.error(f"--n must be >= 1, got {args.n}")

    from envs import grasp_model as gm
    from envs.grasp_reference import ReferenceRunner

    rng = np.random.default_rng(args.seed)
    largest = 0.0
    with ReferenceRunner(gm.GraspConfig()) as runner:
        for name, dist in (("wide", wide), ("edge", edge)):
            x = dist(rng, args.n, gm.BRICK_CENTRE)
            _, success, info = runner(x)
            offset = np.linalg.norm(x[:, :2] - gm.BRICK_CENTRE[:2], axis=1)
            print(f"{name}: {args.n} attempts, success {success.mean():.3f}, start free "
                  f"{1 - info['start_penetration'].mean():.3f}")
            for hi in np.arange(0.005, 0.0601, 0.005):
                ring = (offset >= hi - 0.005) & (offset < hi)
                if ring.any():
                    print(f"  offset {1e3 * (hi - 0.005):4.0f}-{1e3 * hi:2.0f} mm: "
                          f"{ring.sum():5d} attempts, success {success[ring].mean():.3f}")
            if success.any():
                largest = max(largest, float(offset[success].max()))
    print(f"largest TCP offset of a success: {1e3 * largest:.1f} mm")
    return 0


if __name__ == "__main__":
    sys.exit(main())
