"""Figures of the thesis (Ch. 6) as PNG files, drawn with matplotlib's Agg canvas.

No pyplot and no global state: every function builds a ``matplotlib.figure.Figure``,
saves it to ``path`` and returns ``path``. Inputs are numpy arrays (jax arrays are
converted), or callables mapping points (N, D) to values (N,).

* :func:`plot_density_pair` -- target and policy densities side by side on a 2-D box
  (Figs 6.1-6.8): each panel shows exp(log f - max log f) on a regular grid.
* :func:`plot_planar_postures` -- planar-arm postures coloured by reward, target
  samples beside policy samples (Figs 6.9, 6.10).
* :func:`plot_yaw_slices` -- grasp3: 2-D histograms of (px, py) in 20 slices of the
  yaw angle (Fig. 6.12).
* :func:`plot_marginals` -- 1-D histograms per dimension (targets with D > 3).
* :func:`plot_training_curves` -- per-epoch metrics from ``metrics.jsonl`` records.
* :func:`plot_image_grid` -- rendered grasp attempts, one row per sample (Fig. 6.11,
  Appendix B).
* :func:`plot_policy` -- the figure that fits a target (dispatch on name and dim).
"""

from __future__ import annotations

import math
import os
from typing import Callable, Mapping, Sequence

import matplotlib
import numpy as np
from matplotlib import cm, colors
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
import matplotlib.image as mpimg

__all__ = [
    "density_grid",
    "plot_density_pair",
    "planar_joint_positions",
    "plot_planar_postures",
    "plot_yaw_slices",
    "plot_yaw_modes",
    "plot_pose_grasps",
    "plot_marginals",
    "plot_training_curves",
    "plot_image_grid",
    "importance_resample",
    "plot_policy",
]

ArrayFn = Callable[[np.ndarray], np.ndarray]


def _save(fig: Figure, path: str | os.PathLike) -> str:
    path = os.fspath(path)
    parent = os.path.dirname(path)
    if parent:
        os.makedirs(parent, exist_ok=True)
    fig.savefig(path, dpi=fig.dpi, bbox_inches="tight")
    return path


def _batched(fn: ArrayFn, points: np.ndarray, batch: int = 8192) -> np.ndarray:
    """fn over points in batches of one fixed size (the last padded), so a jitted fn compiles once."""
    n = len(points)
    batch = min(batch, n)
    out = []
    for i in range(0, n, batch):
        part = points[i:i + batch]
        pad = batch - len(part)
        if pad:
            part = np.concatenate([part, np.repeat(part[-1:], pad, axis=0)])
        out.append(np.asarray(fn(part), dtype=np.float64)[:batch - pad])
    return np.concatenate(out)


def density_grid(log_fn: ArrayFn, low: Sequence[float], high: Sequence[float], resolution: int = 200):
    """Evaluates ``log_fn`` on the cell centres of a resolution x resolution grid.

    Returns (values (resolution, resolution) indexed [y, x], extent (x0, x1, y0, y1)).
    """
    if resolution < 2:
        raise ValueError(f"resolution must be >= 2, got {resolution}")
    low = np.asarray(low, np.float64)
    high = np.asarray(high, np.float64)
    if low.shape != (2,) or high.shape != (2,):
        raise ValueError(f"density_grid needs a 2-D box, got low {low.shape} and high {high.shape}")
    step = (high - low) / resolution
    xs = low[0] + step[0] * (np.arange(resolution) + 0.5)
    ys = low[1] + step[1] * (np.arange(resolution) + 0.5)
    gx, gy = np.meshgrid(xs, ys)
    pts = np.stack([gx.ravel(), gy.ravel()], axis=-1).astype(np.float32)
    values = _batched(log_fn, pts).reshape(resolution, resolution)
    return values, (low[0], high[0], low[1], high[1])


def _density_image(ax, log_values: np.ndarray, extent, title: str) -> None:
    finite = np.isfinite(log_values)
    top = np.max(log_values[finite]) if finite.any() else 0.0
    dens = np.where(finite, np.exp(np.clip(log_values - top, -700.0, 0.0)), 0.0)
    ax.imshow(dens, origin="lower", extent=extent, cmap="viridis", aspect="auto", interpolation="nearest")
    ax.set_title(title)
    ax.set_xlabel("$x_1$")
    ax.set_ylabel("$x_2$")


def plot_density_pair(target_log_fn: ArrayFn, policy_log_fn: ArrayFn, low, high, path, *,
                      resolution: int = 200, titles: Sequence[str] = ("target", "policy"),
                      suptitle: str | None = None, samples: np.ndarray | None = None) -> str:
    """Target and policy densities side by side on a 2-D box (thesis Figs 6.1-6.8).

    Each panel is exp(f - max f) of its log-density f on the grid (so both are
    scaled to peak 1; the normalisers don't matter). ``samples`` (N, 2), when
    given, are drawn as dots over the policy panel.
    """
    tgt, extent = density_grid(target_log_fn, low, high, resolution)
    pol, _ = density_grid(policy_log_fn, low, high, resolution)
    fig = Figure(figsize=(9.0, 4.2), dpi=100, layout="constrained")
    axes = fig.subplots(1, 2)
    _density_image(axes[0], tgt, extent, titles[0])
    _density_image(axes[1], pol, extent, titles[1])
    if samples is not None:
        s = np.asarray(samples)
        axes[1].scatter(s[:, 0], s[:, 1], s=1.0, c="white", alpha=0.3, linewidths=0)
        axes[1].set_xlim(extent[0], extent[1])
        axes[1].set_ylim(extent[2], extent[3])
    if suptitle:
        fig.suptitle(suptitle)
    return _save(fig, path)


def planar_joint_positions(x: np.ndarray, total_length: float = 3.0) -> np.ndarray:
    """Forward kinematics of the planar arm (METHOD.md §4): joints (N, n+1, 2), base at 0.

    x (N, n) are relative joint angles; link i has length total_length / n and
    absolute angle sum_{j<=i} x_j.
    """
    x = np.asarray(x, np.float64)
    if x.ndim != 2:
        raise ValueError(f"x must have shape (N, n), got {x.shape}")
    n = x.shape[1]
    angles = np.cumsum(x, axis=1)
    steps = (total_length / n) * np.stack([np.cos(angles), np.sin(angles)], axis=-1)
    return np.concatenate([np.zeros((x.shape[0], 1, 2)), np.cumsum(steps, axis=1)], axis=1)


def _postures(fig, ax, x, reward, total_length, goal, title):
    joints = planar_joint_positions(x, total_length)
    finite = reward[np.isfinite(reward)]
    lo, hi = (np.percentile(finite, 5), finite.max()) if finite.size else (0.0, 1.0)
    norm = colors.Normalize(vmin=lo, vmax=max(hi, lo + 1e-6), clip=True)
    cmap = matplotlib.colormaps["jet"]
    order = np.argsort(reward)  # high rewards drawn last, on top
    ranks = np.empty_like(order)
    ranks[order] = np.arange(len(order))
    rgba = cmap(norm(reward))
    rgba[:, 3] = 0.15 + 0.7 * ranks / max(len(order) - 1, 1)
    ax.add_collection(LineCollection(joints[order], colors=rgba[order], linewidths=1.0))
    ax.plot([goal[0]], [goal[1]], marker="x", color="black", markersize=8, mew=2)
    ax.set_xlim(-total_length * 1.05, total_length * 1.05)
    ax.set_ylim(-total_length * 1.05, total_length * 1.05)
    ax.set_aspect("equal")
    q = np.exp(reward)
    ax.set_title(f"{title}\nexp r: max {q.max():.3g}, min {q.min():.3g}, mean {q.mean():.3g}", fontsize=9)
    fig.colorbar(cm.ScalarMappable(norm=norm, cmap=cmap), ax=ax, shrink=0.8, label="reward r(x)")


def plot_planar_postures(target_x, target_reward, policy_x, policy_reward, path, *,
                         total_length: float = 3.0, goal: Sequence[float] = (2.0, 0.0),
                         max_postures: int = 400, suptitle: str | None = None,
                         titles: Sequence[str] = ("target", "policy")) -> str:
    """Planar-arm postures coloured by reward: target samples beside policy samples (Figs 6.9, 6.10).

    Warm colours and opaque lines are high rewards r(x); as in the thesis each panel
    has its own colour bar (5th percentile to maximum) and its title gives max, min
    and mean of exp r(x). At most ``max_postures`` of each set are drawn.
    """
    tx, tr = np.asarray(target_x)[:max_postures], np.asarray(target_reward, np.float64)[:max_postures]
    px, pr = np.asarray(policy_x)[:max_postures], np.asarray(policy_reward, np.float64)[:max_postures]
    fig = Figure(figsize=(11.0, 4.6), dpi=100, layout="constrained")
    axes = fig.subplots(1, 2)
    _postures(fig, axes[0], tx, tr, total_length, goal, titles[0])
    _postures(fig, axes[1], px, pr, total_length, goal, titles[1])
    if suptitle:
        fig.suptitle(suptitle)
    return _save(fig, path)


def plot_yaw_slices(x, low, high, path, *, num_slices: int = 20, bins: int = 30,
                    dims: tuple[int, int, int] = (0, 1, 2), suptitle: str | None = None) -> str:
    """2-D histograms of (px, py) per slice of the yaw angle (thesis Fig. 6.12).

    x (N, D); ``dims`` picks (px, py, yaw). Yaw in [low, high] of its dimension is
    cut into ``num_slices`` equal slices; panel titles give the slice in units of π.
    """
    x = np.asarray(x, np.float64)
    low = np.asarray(low, np.float64)
    high = np.asarray(high, np.float64)
    ix, iy, iyaw = dims
    edges = np.linspace(low[iyaw], high[iyaw], num_slices + 1)
    cols = 5
    rows = math.ceil(num_slices / cols)
    fig = Figure(figsize=(2.4 * cols, 2.3 * rows), dpi=100, layout="constrained")
    axes = np.asarray(fig.subplots(rows, cols, squeeze=False, sharex=True, sharey=True))
    hist_range = [[low[ix], high[ix]], [low[iy], high[iy]]]
    counts = []
    for k in range(num_slices):
        inside = (x[:, iyaw] >= edges[k]) & ((x[:, iyaw] < edges[k + 1]) | (k == num_slices - 1))
        h, _, _ = np.histogram2d(x[inside, ix], x[inside, iy], bins=bins, range=hist_range)
        counts.append(h)
    vmax = max(max(h.max() for h in counts), 1.0)
    for k, ax in enumerate(axes.ravel()):
        if k >= num_slices:
            ax.axis("off")
            continue
        ax.imshow(counts[k].T, origin="lower", aspect="auto", cmap="viridis", vmin=0, vmax=vmax,
                  extent=(low[ix], high[ix], low[iy], high[iy]), interpolation="nearest")
        ax.set_title(f"yaw [{edges[k] / np.pi:.1f}π, {edges[k + 1] / np.pi:.1f}π]  n={int(counts[k].sum())}",
                     fontsize=8)
        ax.tick_params(labelsize=6)
        ax.label_outer()
    fig.supxlabel("$p_x$ (m)")
    fig.supylabel("$p_y$ (m)")
    if suptitle:
        fig.suptitle(suptitle)
    return _save(fig, path)


def plot_yaw_modes(counts, mode, path, *, all_counts=None, min_share: float = 0.02,
                   title: str | None = None) -> str:
    """Circular histogram of the successes' yaw (mod 2π), each mode in its own colour.

    counts (B,) successes per bin and mode (B,) their mode index or -1 (``envs.grasp.yaw_mode_bins``);
    ``all_counts`` (B,) every sample per bin, drawn behind in grey; the dashed circle is the
    ``min_share`` of the successes a bin needs to count.
    """
    counts = np.asarray(counts, np.float64)
    mode = np.asarray(mode)
    num_bins = counts.shape[0]
    width = 2 * np.pi / num_bins
    centres = (np.arange(num_bins) + 0.5) * width
    fig = Figure(figsize=(5.0, 5.2), dpi=100, layout="constrained")
    ax = fig.add_subplot(projection="polar")
    total = max(counts.sum(), 1.0)
    if all_counts is not None:
        all_share = np.asarray(all_counts, np.float64) / max(np.sum(all_counts), 1.0)
        ax.bar(centres, all_share, width=width, color="0.85", edgecolor="none", label="all samples")
    palette = matplotlib.colormaps["tab10"]
    colours = [palette(int(k) % 10) if k >= 0 else "0.55" for k in mode]
    ax.bar(centres, counts / total, width=width, color=colours, edgecolor="white", linewidth=0.5,
           label="successes")
    theta = np.linspace(0, 2 * np.pi, 200)
    ax.plot(theta, np.full_like(theta, max(min_share, 1.0 / total)), "k--", linewidth=0.8)
    ax.set_xticks(np.arange(8) * np.pi / 4)
    ax.set_xticklabels(["0", "π/4", "π/2", "3π/4", "π", "5π/4", "3π/2", "7π/4"])
    ax.tick_params(labelsize=7)
    num_modes = int(mode.max()) + 1 if mode.size else 0
    ax.set_title(title or f"yaw of the successes: {num_modes} mode(s)", fontsize=9)
    ax.legend(loc="lower left", bbox_to_anchor=(-0.1, -0.12), fontsize=7, frameon=False)
    return _save(fig, path)


def plot_marginals(x, low, high, path, *, names: Sequence[str] | None = None, bins: int = 40,
                   reference: np.ndarray | None = None, suptitle: str | None = None) -> str:
    """Histograms of each dimension of x (N, D) over its box range, ``reference`` overlaid."""
    x = np.asarray(x, np.float64)
    d = x.shape[1]
    names = list(names) if names is not None else [f"$x_{{{i + 1}}}$" for i in range(d)]
    cols = min(d, 4)
    rows = math.ceil(d / cols)
    fig = Figure(figsize=(3.0 * cols, 2.4 * rows), dpi=100, layout="constrained")
    axes = np.asarray(fig.subplots(rows, cols, squeeze=False))
    for i, ax in enumerate(axes.ravel()):
        if i >= d:
            ax.axis("off")
            continue
        rng = (float(low[i]), float(high[i]))
        if reference is not None:
            ax.hist(np.asarray(reference)[:, i], bins=bins, range=rng, density=True, alpha=0.5,
                    color="gray", label="target")
        ax.hist(x[:, i], bins=bins, range=rng, density=True, histtype="step", color="C0", label="policy")
        ax.set_title(names[i], fontsize=9)
        ax.tick_params(labelsize=7)
    if reference is not None:
        axes.ravel()[0].legend(fontsize=7)
    if suptitle:
        fig.suptitle(suptitle)
    return _save(fig, path)


def plot_training_curves(records: Sequence[Mapping[str, float]], path, *, keys: Sequence[str] | None = None,
                         x_key: str = "epoch", suptitle: str | None = None) -> str:
    """One panel per metric against ``x_key`` (records as read from ``metrics.jsonl``)."""
    if not records:
        raise ValueError("no records to plot")
    if keys is None:
        keys = [k for k, v in records[-1].items()
                if k != x_key and isinstance(v, (int, float)) and not isinstance(v, bool)]
    keys = list(keys)
    if not keys:
        raise ValueError("records hold no numeric metric to plot")
    xs = np.asarray([r.get(x_key, i) for i, r in enumerate(records)], np.float64)
    cols = min(len(keys), 3)
    rows = math.ceil(len(keys) / cols)
    fig = Figure(figsize=(4.0 * cols, 2.8 * rows), dpi=100)
    axes = np.asarray(fig.subplots(rows, cols, squeeze=False))
    for i, ax in enumerate(axes.ravel()):
        if i >= len(keys):
            ax.axis("off")
            continue
        ys = np.asarray([r.get(keys[i], np.nan) for r in records], np.float64)
        ax.plot(xs, ys, lw=1.2)
        ax.set_title(keys[i], fontsize=9)
        ax.set_xlabel(x_key, fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    if suptitle:
        fig.suptitle(suptitle)
    fig.tight_layout()
    return _save(fig, path)


def plot_pose_grasps(panels, path, *, half_size, suptitle: str | None = None, max_drawn: int = 60) -> str:
    """Top view of grasps at several brick poses, one panel per pose.

    panels: a sequence of (c, x7, success, title): c = (x, y, yaw) the brick's pose, x7 (N, 7)
    grasp7 actions in the world frame, success (N,) bool; ``half_size`` the brick's (hx, hy)
    half extents (m). Each panel draws the brick's footprint at c, every TCP (green: success,
    red: failure) and, for the first ``max_drawn`` grasps, the line between the two pads
    (the closing axis, the hand's y at its yaw) at the commanded opening + 8 mm, in a
    6 x 6 cm window about the brick.
    """
    n = len(panels)
    cols = min(n, 3)
    rows = (n + cols - 1) // cols
    fig = Figure(figsize=(3.2 * cols, 3.2 * rows + 0.4), dpi=100, layout="constrained")
    hx, hy = float(half_size[0]), float(half_size[1])
    corners = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy], [hx, hy]])
    for k, (c, x7, success, title) in enumerate(panels):
        ax = fig.add_subplot(rows, cols, k + 1)
        c = np.asarray(c, np.float64)
        x7 = np.asarray(x7, np.float64)
        success = np.asarray(success, bool)
        rot = np.array([[np.cos(c[2]), -np.sin(c[2])], [np.sin(c[2]), np.cos(c[2])]])
        foot = corners @ rot.T + c[:2]
        ax.fill(foot[:, 0], foot[:, 1], color="0.8", zorder=1)
        ax.plot(foot[:, 0], foot[:, 1], color="0.4", linewidth=0.8, zorder=2)
        for i in range(min(max_drawn, len(x7))):
            half = 0.5 * x7[i, 6] + 0.004
            d = half * np.array([-np.sin(x7[i, 5]), np.cos(x7[i, 5])])
            ax.plot([x7[i, 0] - d[0], x7[i, 0] + d[0]], [x7[i, 1] - d[1], x7[i, 1] + d[1]],
                    color="tab:green" if success[i] else "tab:red", linewidth=0.5, alpha=0.5, zorder=3)
        ax.scatter(x7[~success, 0], x7[~success, 1], s=4, color="tab:red", zorder=4, label="failure")
        ax.scatter(x7[success, 0], x7[success, 1], s=4, color="tab:green", zorder=5, label="success")
        ax.set_xlim(c[0] - 0.03, c[0] + 0.03)
        ax.set_ylim(c[1] - 0.03, c[1] + 0.03)
        ax.set_aspect("equal")
        ax.tick_params(labelsize=6)
        ax.set_title(title, fontsize=8)
        if k == 0:
            ax.legend(loc="upper left", fontsize=6, frameon=False)
    if suptitle:
        fig.suptitle(suptitle, fontsize=9)
    return _save(fig, path)


def plot_image_grid(rows: Sequence[Sequence[str]], path, *, row_titles: Sequence[str] | None = None,
                    col_titles: Sequence[str] | None = None, suptitle: str | None = None) -> str:
    """Images (PNG paths) in a grid, one row per sample (Fig. 6.11, Appendix B)."""
    if not rows or not any(rows):
        raise ValueError("no images to plot")
    nrows = len(rows)
    ncols = max(len(r) for r in rows)
    fig = Figure(figsize=(2.6 * ncols, 2.2 * nrows), dpi=100, layout="constrained")  # no fixed margins:
    axes = np.asarray(fig.subplots(nrows, ncols, squeeze=False))  # a tall grid keeps its title on its top row
    for i in range(nrows):
        for j in range(ncols):
            ax = axes[i, j]
            ax.set_xticks([])
            ax.set_yticks([])
            for side in ax.spines.values():
                side.set_visible(False)
            if j < len(rows[i]):
                ax.imshow(mpimg.imread(rows[i][j]))
            if i == 0 and col_titles is not None and j < len(col_titles):
                ax.set_title(col_titles[j], fontsize=9)
        if row_titles is not None and i < len(row_titles):
            axes[i, 0].set_ylabel(row_titles[i], fontsize=8, rotation=0, ha="right", va="center")
    if suptitle:
        fig.suptitle(suptitle)
    return _save(fig, path)


def importance_resample(reward_fn: ArrayFn, low, high, num: int, *, alpha: float = 1.0,
                        proposals: int = 200_000, seed: int = 0):
    """Approximate samples of q~^(1/alpha) on the box by sampling-importance-resampling.

    Draws ``proposals`` points uniformly on the box, weights them w_i ∝ exp(r(x_i)/alpha)
    and resamples ``num`` of them with replacement. Returns (x (num, D), r (num,),
    effective sample size sum(w)^2 / sum(w^2) of the proposals). Good enough for a
    figure when the ESS is in the hundreds; not an evaluation yardstick.
    """
    rng = np.random.default_rng(seed)
    low = np.asarray(low, np.float64)
    high = np.asarray(high, np.float64)
    u = rng.uniform(low, high, size=(proposals, low.shape[0])).astype(np.float32)
    r = _batched(reward_fn, u)
    logw = r / alpha
    logw = np.where(np.isfinite(logw), logw, -np.inf)
    w = np.exp(logw - logw.max())
    w /= w.sum()
    ess = 1.0 / np.sum(w ** 2)
    idx = rng.choice(proposals, size=num, replace=True, p=w)
    return u[idx], r[idx], float(ess)


def plot_policy(target, policy_log_fn: ArrayFn | None, policy_x: np.ndarray, path, *,
                alpha: float = 1.0, policy_reward: np.ndarray | None = None,
                suptitle: str | None = None, resolution: int = 200) -> str:
    """The figure that fits ``target`` (an ``envs`` Target) for a trained policy.

    * D = 2 (gmm, sparse_gmm, gmm40): densities of the tempered target q~^(1/alpha)
      and of the policy, side by side.
    * planar: postures coloured by reward; target samples by importance resampling.
    * grasp3: 20 yaw slices of (px, py) histograms of the policy samples.
    * anything else: marginal histograms per dimension.
    """
    import jax  # only here: the rest of this module needs numpy alone

    name = getattr(target, "name", "")
    low, high = np.asarray(target.low), np.asarray(target.high)
    jit_reward = jax.jit(target.reward)
    reward = lambda x: np.asarray(jit_reward(x))  # noqa: E731
    if name.startswith("planar"):
        tx, tr, _ = importance_resample(reward, low, high, min(len(policy_x), 400), alpha=alpha)
        pr = policy_reward if policy_reward is not None else _batched(reward, np.asarray(policy_x, np.float32))
        info = getattr(target, "info", None) or {}
        total = float(info["link_length"]) * int(info["n_links"]) if "link_length" in info else 3.0
        goal = tuple(np.asarray(info.get("goal", (2.0, 0.0)), np.float64))
        return plot_planar_postures(tx, tr, policy_x, pr, path, total_length=total, goal=goal, suptitle=suptitle,
                                    titles=(f"target $\\tilde q^{{1/\\alpha}}$, α={alpha:g} (importance-resampled)",
                                            "policy"))
    if name == "grasp3":
        return plot_yaw_slices(policy_x, low, high, path, suptitle=suptitle)
    if target.dim == 2 and policy_log_fn is not None:
        return plot_density_pair(lambda x: reward(x) / alpha, policy_log_fn, low, high, path,
                                 titles=(f"target $\\tilde q^{{1/\\alpha}}$, α={alpha:g}", "policy"),
                                 suptitle=suptitle, resolution=resolution)
    names = None
    if name == "grasp7":  # METHOD §5's action
        names = ["$p_x$ (m)", "$p_y$ (m)", "$p_z$ (m)", "roll (rad)", "pitch (rad)", "yaw (rad)", "gap (m)"]
    return plot_marginals(policy_x, low, high, path, names=names, suptitle=suptitle)
