"""Figures of an evaluation: trajectories (PNG), an episode animation (GIF), the noise sweep and
the LiDAR faults.

All three are drawn from what `evaluation` recorded: GetArenaState snapshots of evaluation
episode 0 (the same seed for every controller) and the sweep's statistics rows.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from uav_env.render import UAV_COLOURS, render_arena

if TYPE_CHECKING:
    from .episodes import EvalResult


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _colour(slot: int) -> tuple[float, float, float]:
    r, g, b = UAV_COLOURS[slot % len(UAV_COLOURS)]
    return (r / 255, g / 255, b / 255)


def _draw_obstacles(ax, state) -> None:
    from matplotlib.patches import Circle, Rectangle

    for ob in state.obstacles:
        p = ob.position
        kind = ob.WhichOneof("shape")
        style = {"color": "0.35" if ob.moving else "0.6", "zorder": 1}
        if kind == "box":
            h = ob.box.half_extents_m
            ax.add_patch(Rectangle((p.x - h.x, p.y - h.y), 2 * h.x, 2 * h.y, **style))
        elif kind == "cylinder":
            ax.add_patch(Circle((p.x, p.y), ob.cylinder.radius_m, **style))
        elif kind == "sphere":
            ax.add_patch(Circle((p.x, p.y), ob.sphere.radius_m, **style))


def trajectories(results: list[EvalResult], path: Path) -> Path | None:
    """One panel per controller: episode 0's paths, starts (o), targets (x), collisions (red)."""
    recorded = [r for r in results if r.recording]
    if not recorded:
        return None
    plt = _pyplot()
    cols = min(len(recorded), 4)
    rows = math.ceil(len(recorded) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 4 * rows), squeeze=False)
    for ax, result in zip(axes.flat, recorded, strict=False):
        states = result.recording
        first = states[0]
        _draw_obstacles(ax, first)
        u_count = len(first.uavs)
        paths: list[list[tuple[float, float]]] = [[] for _ in range(u_count)]
        for state in states:
            for i, uav in enumerate(state.uavs):
                if uav.active or not paths[i]:
                    paths[i].append((uav.position.x, uav.position.y))
        metrics = result.episodes[0].uavs if result.episodes else []
        for i, pts in enumerate(paths):
            xy = np.asarray(pts)
            c = _colour(i)
            ax.plot(xy[:, 0], xy[:, 1], "-", color=c, lw=1.8, zorder=2)
            ax.plot(*xy[0], "o", color=c, ms=6, zorder=3)
            target = first.uavs[i].target
            ax.plot(target.x, target.y, "x", color=c, ms=9, mew=2, zorder=3)
            if i < len(metrics) and metrics[i]["collided"]:
                ax.plot(*xy[-1], "X", color="red", ms=11, zorder=4)
        reached = sum(m["reached"] for m in metrics)
        collided = sum(m["collided"] for m in metrics)
        ax.set_title(f"{result.name}: {reached}/{u_count} reached, {collided} collided")
        ax.set_xlim(0, first.world_size_m.x)
        ax.set_ylim(0, first.world_size_m.y)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    for ax in list(axes.flat)[len(recorded) :]:
        ax.axis("off")
    seed = recorded[0].episodes[0].seed if recorded[0].episodes else "?"
    fig.suptitle(f"evaluation episode 0 (seed {seed})")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def animation(
    result: EvalResult,
    path: Path,
    *,
    width: int = 360,
    max_frames: int = 150,
    fps: int = 15,
    map_overlay: str | int | None = "team",
) -> Path | None:
    """Episode 0 of `result` as a GIF of `uav_env.render` frames (every k-th step); on a mapping
    scenario each frame shows the fused maps as they grow (`map_overlay`, as
    `uav_env.render.render_arena` takes it: the team's union by default)."""
    if not result.recording:
        return None
    import imageio.v3 as iio

    states = result.recording
    stride = max(1, math.ceil(len(states) / max_frames))
    picked = states[::stride]
    if picked[-1] is not states[-1]:
        picked.append(states[-1])
    frames = [render_arena(s, width=width, map_overlay=map_overlay) for s in picked]
    frames += [frames[-1]] * fps  # hold the last frame for a second
    iio.imwrite(path, np.stack(frames), duration=1000 / fps, loop=0)
    return path


def sweep(rows: list[dict[str, Any]], path: Path) -> Path:
    """Success and collisions/episode vs LiDAR noise σ, one column per dropout level."""
    plt = _pyplot()
    rows = [r for r in rows if not r.get("fault")]
    dropouts = sorted({r["dropout"] for r in rows})
    policies = list(dict.fromkeys(r["policy"] for r in rows))
    fig, axes = plt.subplots(
        2, len(dropouts), figsize=(4.2 * len(dropouts), 7), squeeze=False, sharex=True
    )
    for col, dropout in enumerate(dropouts):
        for k, policy in enumerate(policies):
            sel = sorted(
                (r for r in rows if r["policy"] == policy and r["dropout"] == dropout),
                key=lambda r: r["noise_std"],
            )
            x = [r["noise_std"] for r in sel]
            c = f"C{k}"
            for row, key, scale in ((0, "success", 100.0), (1, "collisions", 1.0)):
                ax = axes[row, col]
                y = np.array([r[key]["value"] for r in sel], dtype=float) * scale
                lo = np.array([r[key]["low"] for r in sel], dtype=float) * scale
                hi = np.array([r[key]["high"] for r in sel], dtype=float) * scale
                ax.plot(x, y, "o-", color=c, label=policy)
                ax.fill_between(x, lo, hi, color=c, alpha=0.15)
        axes[0, col].set_title(f"LiDAR dropout {dropout:g}")
        axes[0, col].set_ylabel("success % (UAV episodes)")
        axes[1, col].set_ylabel("collisions / episode")
        axes[1, col].set_xlabel("LiDAR noise σ (m)")
        axes[0, col].set_ylim(-2, 102)
        axes[1, col].set_ylim(bottom=0)
    axes[0, 0].legend(loc="lower left")
    fig.suptitle("Robustness to LiDAR noise and dropout (95% intervals shaded)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def faults(rows: list[dict[str, Any]], path: Path) -> Path | None:
    """Success and collisions/episode under each LiDAR fault (bars with 95% intervals), the
    fault-free point of the sweep first; None when the sweep has no fault rows."""
    clean = [r for r in rows if not r.get("fault") and r["noise_std"] == 0 and r["dropout"] == 0]
    faulty = [r for r in rows if r.get("fault")]
    if not faulty:
        return None
    plt = _pyplot()
    conditions = ["none", *dict.fromkeys(r["fault"] for r in faulty)]
    policies = list(dict.fromkeys(r["policy"] for r in faulty))
    width = 0.8 / len(policies)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for k, policy in enumerate(policies):
        by = {r.get("fault") or "none": r for r in clean + faulty if r["policy"] == policy}
        x = np.arange(len(conditions)) + (k - (len(policies) - 1) / 2) * width
        for ax, key, scale in ((axes[0], "success", 100.0), (axes[1], "collisions", 1.0)):
            est = [by[c][key] if c in by else None for c in conditions]
            y = np.array([e["value"] if e else np.nan for e in est], dtype=float) * scale
            lo = np.array([e["low"] if e else np.nan for e in est], dtype=float) * scale
            hi = np.array([e["high"] if e else np.nan for e in est], dtype=float) * scale
            err = np.nan_to_num(np.stack([y - lo, hi - y]))
            ax.bar(x, y, width, yerr=err, capsize=2, color=f"C{k}", label=policy)
    for ax, label in ((axes[0], "success % (UAV episodes)"), (axes[1], "collisions / episode")):
        ax.set_xticks(np.arange(len(conditions)), conditions)
        ax.set_ylabel(label)
        ax.set_xlabel("LiDAR fault (documented defaults)")
    axes[0].set_ylim(0, 102)
    axes[0].legend(loc="lower left", fontsize="small")
    fig.suptitle("Robustness to LiDAR faults (95% intervals)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def bench_figure(rows: list[tuple[str, str, dict[str, Any]]], path: Path) -> Path:
    """Success against collisions per episode, one panel per preset, a point per policy with
    its interval (one run) or its spread over runs (several): `uav_env_train.bench`'s rows."""
    plt = _pyplot()
    presets = list(dict.fromkeys(preset for preset, _, _ in rows))
    policies = list(dict.fromkeys(label for _, label, _ in rows))
    cols = min(3, len(presets))
    fig, axes = plt.subplots(
        -(-len(presets) // cols), cols, figsize=(4.2 * cols, 3.6 * -(-len(presets) // cols))
    )
    flat = [axes] if len(presets) == 1 else list(getattr(axes, "flat", axes))
    for ax, preset in zip(flat, presets, strict=False):
        for preset_, label, agg in rows:
            if preset_ != preset or "error" in agg:
                continue
            s, c = agg["success"], agg["collisions"]
            x, y = c["value"], 100 * s["value"]
            xerr = [[max(0.0, x - c["low"])], [max(0.0, c["high"] - x)]]
            yerr = [[max(0.0, y - 100 * s["low"])], [max(0.0, 100 * s["high"] - y)]]
            k = policies.index(label)
            # Markers shrink down the legend, so policies on the same point all show.
            ax.errorbar(
                x, y, xerr=xerr, yerr=yerr, fmt="osD^vP"[k % 6], capsize=3, label=label,
                color=_colour(k), markersize=max(3, 10 - 1.5 * k), alpha=0.85,
            )  # fmt: skip
        ax.set_title(preset)
        ax.set_xlabel("collisions per episode")
        ax.set_ylabel("success %")
        ax.grid(alpha=0.3)
    for ax in flat[len(presets) :]:
        ax.set_visible(False)
    handles, labels = flat[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(6, len(labels)))
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
