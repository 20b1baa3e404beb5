"""Herder speed of real humans against a preset's herder speed limit (issue 13).

The world clips every herder command to ±``herder_max_speed`` on each axis (world x and y), every
frame (``herding.dynamics.clean_command``); the ``lab-2020`` preset keeps the paper's 1 m/s
(§4.1). This script measures the human herders of the lab's released trials (read by
``herding.humans.read_human_dir``, grouped by ``herding.humans.human_group``: expert and novice
pairs; trials of anything else are skipped) in the same terms, as the target physics was checked
against them (``herding calibrate``):

- **velocity over a window** w, m/s: v(t_k) = (p(t_k) − p(t_k − w)) / w per axis, with the
  recorded path p linearly interpolated in recorded time, for every frame k with t_k − w ≥ t_0;
  "frame" is frame to frame, (p_k − p_{k−1}) / (t_k − t_{k−1});
- **faster axis**: max(|v_x|, |v_y|) of one herder in one frame, the figure that decides whether
  the per-axis clip binds. Percentiles 50, 90, 99, 99.9 and the maximum, pooled over the frames
  and both herders of a group's trials;
- **over the limit**: the fraction of herder-frames whose faster axis exceeds the limit, the
  fraction of single axis samples that do, the share of those herder-frames in the first
  OPENING_S of a trial and the fraction over the limit after it;
- **|a|**, m/s²: the acceleration those velocities imply, |v_k − v_{k−1}| / (t_k − t_{k−1}) (the
  norm of the 2-D vector), per herder and frame: p50 and p99;
- **sampling**: the recorded time step (median, min, max), the fraction of herder-frames with the
  position exactly repeated, the smallest non-zero step on an axis (the position resolution);
- **frame-to-frame against the local mean**: each frame's velocity against the mean velocity
  over the centred window of CENTRED_S around it (v̄): the share of over-limit axis samples whose
  v̄ is within the limit, the lag-1 autocorrelation of v − v̄ (white noise of the position gives
  about −0.5; smooth motion, about 0 or more) and the distribution of v / v̄ where |v̄| > MOVING.

    .venv/bin/python benchmarks/herder_speed.py                      # ../shared/human
    .venv/bin/python benchmarks/herder_speed.py --humans DIR --windows 0.1 0.2

Prints the table and writes ``RESULTS/herder_speed.{txt,json}`` (default benchmarks/results).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from herding.config import PRESETS, preset
from herding.files import atomic_write, atomic_write_json
from herding.humans import human_group, read_human_dir
from herding.record import Trial

ROOT = Path(__file__).resolve().parents[1]
WINDOWS_S = (0.05, 0.1, 0.2)
"""Default smoothing windows, s (besides frame to frame)."""
QUANTILES = (50.0, 90.0, 99.0, 99.9)
"""Percentiles of the faster axis's speed that the table gives (and the maximum)."""
OPENING_S = 4.0
"""The opening of a trial, s: the herders' first run from their start to the herd."""
CENTRED_S = 0.1
"""Width of the centred window of the local mean a frame's velocity is compared with, s."""
MOVING = 0.5
"""|v̄| above which the ratio v / v̄ is taken, m/s (a moving herder)."""
RATIO_BINS = np.round(np.arange(0.0, 2.5001, 0.125), 3)
"""Bin edges of the ratio v / v̄ (values beyond fall in the first or last bin)."""
_TIME_SLACK = 1e-9  # s: t_k − w ≥ t_0 within float rounding


def _interp(pos: np.ndarray, time_s: np.ndarray, at: np.ndarray) -> np.ndarray:
    """(N, 2) the path pos (F, 2), m, linearly interpolated at the times ``at`` (N,), s."""
    return np.stack([np.interp(at, time_s, pos[:, a]) for a in range(pos.shape[1])], -1)


def herder_velocities(trial: Trial, window_s: float | None) -> tuple[np.ndarray, np.ndarray]:
    """Both herders' velocity over ``window_s`` seconds (None: frame to frame), see the module
    docstring: ((N, 2 herders, 2 axes) m/s, (N,) the times they are dated at, s)."""
    pos, t = trial.herder_pos, trial.time_s
    if window_s is None:
        return np.diff(pos, axis=0) / np.diff(t)[:, None, None], t[1:]
    end = t[t - window_s >= t[0] - _TIME_SLACK]
    vel = np.stack([(_interp(pos[:, h], t, end) - _interp(pos[:, h], t, end - window_s))
                    / window_s for h in range(pos.shape[1])], 1)
    return vel, end


def _centred_mean(trial: Trial) -> tuple[np.ndarray, np.ndarray]:
    """(frame-to-frame velocities, their centred CENTRED_S means), both (N, 2, 2) m/s, for the
    frames whose centred window lies within the recording."""
    pos, t = trial.herder_pos, trial.time_s
    vel, _ = herder_velocities(trial, None)
    mid = (t[1:] + t[:-1]) / 2.0
    keep = (mid - CENTRED_S / 2 >= t[0] - _TIME_SLACK) & (mid + CENTRED_S / 2 <= t[-1]
                                                         + _TIME_SLACK)
    lo, hi = mid[keep] - CENTRED_S / 2, mid[keep] + CENTRED_S / 2
    mean = np.stack([(_interp(pos[:, h], t, hi) - _interp(pos[:, h], t, lo)) / CENTRED_S
                     for h in range(pos.shape[1])], 1)
    return vel[keep], mean


def _fraction(mask: np.ndarray) -> float | None:
    """The fraction of True in ``mask``, None when it is empty."""
    return float(mask.mean()) if mask.size else None


def _percentiles(values: np.ndarray, qs: Sequence[float]) -> list[float | None]:
    """Percentiles ``qs`` of ``values``, None each when there are none."""
    return [float(v) for v in np.percentile(values, qs)] if values.size else [None] * len(qs)


def window_figures(trials: Sequence[Trial], limit: float, window_s: float | None) -> dict[str, Any]:
    """The speed figures of one window (None: frame to frame) pooled over ``trials``, against
    ``limit`` (m/s per axis); see the module docstring."""
    speeds, times, accel = [], [], []
    for trial in trials:
        vel, t = herder_velocities(trial, window_s)
        speeds.append(np.abs(vel))
        times.append(np.broadcast_to(t[:, None], vel.shape[:2]))
        accel.append((np.linalg.norm(np.diff(vel, axis=0), axis=-1) / np.diff(t)[:, None]).ravel())
    axis = np.concatenate([s.reshape(-1, 2) for s in speeds])  # (herder-frames, 2 axes)
    when = np.concatenate([t.ravel() for t in times])
    faster = axis.max(-1) if axis.size else np.zeros(0)
    over = faster > limit
    opening = when <= OPENING_S
    quantiles = _percentiles(faster, QUANTILES)
    a = np.concatenate(accel)
    a50, a99 = _percentiles(a, (50.0, 99.0))
    return {
        "window_s": window_s,
        "herder_frames": int(faster.size),
        "faster_axis_m_s": {**{f"p{q:g}": v for q, v in zip(QUANTILES, quantiles, strict=True)},
                            "max": float(faster.max()) if faster.size else None},
        "over_limit_frames": _fraction(over),
        "over_limit_axis_samples": _fraction(axis.ravel() > limit),
        "over_limit_share_in_opening": _fraction(opening[over]),
        "over_limit_frames_after_opening": _fraction(over[~opening]),
        "accel_p50_m_s2": a50,
        "accel_p99_m_s2": a99,
    }


def _correlation(x: np.ndarray, y: np.ndarray) -> float | None:
    """Pearson's correlation of x and y, None when either is constant or there are < 2 pairs."""
    if x.size < 2 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return None
    r = float(np.corrcoef(x, y)[0, 1])
    return r if np.isfinite(r) else None


def sampling_figures(trials: Sequence[Trial]) -> dict[str, Any]:
    """The recording's time step (s), repeated herder positions (fraction of herder-frames) and
    the smallest non-zero step on an axis (m), pooled over ``trials``."""
    dt = np.concatenate([np.diff(t.time_s) for t in trials])
    steps = np.concatenate([np.diff(t.herder_pos, axis=0).reshape(-1, 2) for t in trials])
    moved = np.abs(steps[steps != 0.0])
    return {
        "step_s": {"median": float(np.median(dt)), "min": float(dt.min()),
                   "max": float(dt.max())},
        "rate_hz": float(1.0 / np.median(dt)),
        "repeated_positions": _fraction(np.all(steps == 0.0, axis=-1)),
        "smallest_step_m": float(moved.min()) if moved.size else None,
    }


def noise_figures(trials: Sequence[Trial], limit: float) -> dict[str, Any]:
    """Frame-to-frame velocities against their centred CENTRED_S means (module docstring),
    pooled over ``trials`` and over both herders and axes."""
    over_explained, first, second, ratios = [], [], [], []
    for trial in trials:
        vel, mean = _centred_mean(trial)
        over = np.abs(vel) > limit
        over_explained.append(np.abs(mean[over]) <= limit)
        resid = vel - mean
        first.append(resid[:-1].ravel())
        second.append(resid[1:].ravel())
        moving = np.abs(mean) > MOVING
        ratios.append(vel[moving] / mean[moving])
    r1, r2 = np.concatenate(first), np.concatenate(second)
    ratio = np.concatenate(ratios)
    counts, _ = np.histogram(np.clip(ratio, RATIO_BINS[0], RATIO_BINS[-1]), RATIO_BINS)
    return {
        "centred_window_s": CENTRED_S,
        "over_limit_within_limit_on_mean": _fraction(np.concatenate(over_explained)),
        "residual_lag1_autocorrelation": _correlation(r1, r2),
        "moving_m_s": MOVING,
        "ratio_samples": int(ratio.size),
        "ratio_p10_p50_p90": _percentiles(ratio, (10.0, 50.0, 90.0)),
        "ratio_bins": RATIO_BINS.tolist(),
        "ratio_counts": counts.tolist(),
    }


def herder_speed(
    trials: Sequence[Trial], limit: float, windows_s: Sequence[float] = WINDOWS_S
) -> dict[str, dict[str, Any]]:
    """Every figure of the module docstring for each group of people among ``trials`` (expert,
    novice: ``human_group``), against ``limit`` (m/s per axis). Trials of no group are left out.
    Returns {group: {"n_trials", "sampling", "windows": [frame, *windows_s], "noise"}}."""
    groups: dict[str, list[Trial]] = {}
    for trial in trials:
        group = human_group(trial)
        if group is not None:
            groups.setdefault(group, []).append(trial)
    return {
        group: {
            "n_trials": len(members),
            "sampling": sampling_figures(members),
            "windows": [window_figures(members, limit, w) for w in (None, *windows_s)],
            "noise": noise_figures(members, limit),
        }
        for group, members in sorted(groups.items())
    }


def _cell(value: float | None, fmt: str) -> str:
    """``value`` formatted, '—' for None."""
    return "—" if value is None else format(value, fmt)


def format_report(result: dict[str, Any]) -> str:
    """``main``'s result (``herder_speed``'s groups with the limit and the source) as text."""
    limit = result["limit_m_s"]
    lines = [f"Human herders against the {result['preset']} limit: {limit:g} m/s per axis, every "
             f"frame ({result['humans']}; {result['skipped']} trials of no group left out)"]
    head = ("window", *(f"p{q:g}" for q in QUANTILES), "max", ">lim frames", ">lim axes",
            f"in first {OPENING_S:g} s", f">lim after {OPENING_S:g} s", "|a| p50", "|a| p99")
    for group, g in result["groups"].items():
        s = g["sampling"]
        step = s["smallest_step_m"]
        lines += ["", f"{group}: {g['n_trials']} trials, recorded at {s['rate_hz']:.1f} Hz "
                  f"(step {s['step_s']['median']:.4f} s, {s['step_s']['min']:.4f}–"
                  f"{s['step_s']['max']:.4f}); position repeated in "
                  f"{100 * s['repeated_positions']:.1f} % of herder-frames; smallest step "
                  f"{_cell(None if step is None else 1000 * step, '.3f')} mm",
                  "speed of the faster axis, m/s; over the limit, % of herder-frames and of axis "
                  "samples; |a| m/s²"]
        rows = [head]
        for w in g["windows"]:
            q = w["faster_axis_m_s"]
            pct = [w["over_limit_frames"], w["over_limit_axis_samples"],
                   w["over_limit_share_in_opening"], w["over_limit_frames_after_opening"]]
            rows.append((
                "frame" if w["window_s"] is None else f"{w['window_s']:g} s",
                *(_cell(q[f"p{x:g}"], ".3f") for x in QUANTILES), _cell(q["max"], ".3f"),
                *(_cell(None if p is None else 100 * p, ".2f") for p in pct),
                _cell(w["accel_p50_m_s2"], ".1f"), _cell(w["accel_p99_m_s2"], ".1f")))
        widths = [max(len(r[c]) for r in rows) for c in range(len(head))]
        lines += ["  ".join(c.ljust(n) if i == 0 else c.rjust(n)
                            for i, (c, n) in enumerate(zip(r, widths, strict=True)))
                  for r in rows]
        n = g["noise"]
        explained = n["over_limit_within_limit_on_mean"]
        explained = None if explained is None else 100 * explained
        lines.append(
            f"frame to frame against the centred {n['centred_window_s']:g} s mean v̄: "
            f"{_cell(explained, '.1f')} % of the over-limit axis samples "
            f"have |v̄| within the limit; lag-1 autocorrelation of v − v̄ "
            f"{_cell(n['residual_lag1_autocorrelation'], '+.2f')}; v / v̄ where |v̄| > "
            f"{n['moving_m_s']:g} m/s ({n['ratio_samples']} samples), p10 / p50 / p90: "
            + " / ".join(_cell(v, ".2f") for v in n["ratio_p10_p50_p90"]))
        total = max(sum(n["ratio_counts"]), 1)
        for lo, count in zip(n["ratio_bins"], n["ratio_counts"], strict=False):
            lines.append(f"  v/v̄ {lo:5.3f}  {100 * count / total:5.1f} %  "
                         + "#" * round(100 * count / total))
    return "\n".join(lines)


def main() -> int:
    """Measure, print, and write RESULTS/herder_speed.{txt,json}."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--humans", type=Path, default=ROOT.parent / "shared" / "human",
                    help="folder of human trials (lab files and recordings; default "
                    "../shared/human from the repository root)")
    ap.add_argument("--preset", default="lab-2020", choices=sorted(PRESETS),
                    help="the preset whose herder_max_speed is the limit (default lab-2020)")
    ap.add_argument("--windows", type=float, nargs="+", default=list(WINDOWS_S),
                    metavar="SECONDS", help="smoothing windows, s (default 0.05 0.1 0.2)")
    ap.add_argument("--results", type=Path, default=ROOT / "benchmarks" / "results",
                    help="where the report goes (default benchmarks/results)")
    args = ap.parse_args()
    if not args.humans.is_dir():
        ap.error(f"--humans {args.humans}: not a folder")
    if any(w <= 0 for w in args.windows):
        ap.error("--windows: every window must be > 0 s")
    trials = read_human_dir(args.humans)
    limit = preset(args.preset).herder_max_speed
    groups = herder_speed(trials, limit, args.windows)
    if not groups:
        ap.error(f"--humans {args.humans}: no trials of expert or novice pairs")
    result = {"preset": args.preset, "limit_m_s": limit,
              "humans": os.path.relpath(args.humans, ROOT),
              "skipped": len(trials) - sum(g["n_trials"] for g in groups.values()),
              "groups": groups}
    text = format_report(result)
    atomic_write_json(args.results / "herder_speed.json", result)
    atomic_write(args.results / "herder_speed.txt", text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
