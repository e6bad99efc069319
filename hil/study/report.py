"""``DIR/report.md`` of a study, with its plots (matplotlib, Agg backend): read from ``results.csv`` alone.

- Grid: every case's RMSEs; per axis, ``grid_<key>.png`` — each observer's RMSE against that axis (every case a
  dot, the median over the other axes a line) — and the medians as a table.
- Monte Carlo: ``mc_distribution.png`` — each observer's RMSE distribution (box and every sample) — with its
  quantiles; per drawn key, ``mc_<key>.png`` — the RMSE against the drawn value — and the Spearman rank
  correlation of every observer's RMSE with every key (a monotonic sensitivity, blind to the scale of either).
- Failed cases with their errors.

RMSE of the link-position estimate after the observers' first second, in rad: against the emulator's true link
angle (``true``) and against the load encoder (``enc``, the paper's metric).
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from hil.analysis.plots import COLOURS
from hil.study.worker import Row

METRICS = (("true", "against the true link angle"), ("enc", "against the load encoder"))
QUANTILES = (0.0, 0.05, 0.5, 0.95, 1.0)


@dataclass(frozen=True, slots=True)
class Layout:
    """What the report needs to know of the study besides its rows."""

    title: str
    grid_keys: tuple[str, ...]
    draw_keys: tuple[str, ...]
    observers: tuple[str, ...]
    nominal: tuple[tuple[str, float], ...] = ()  # a drawn key's configured value (SI), where it has one


def _ok(rows: Sequence[Row], prefix: str) -> list[Row]:
    return [r for r in rows if str(r["case"]).startswith(prefix) and not r["error"]]


def _num(v: object) -> float:
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else math.nan


def _pos(values: Sequence[float]) -> list[float]:
    """For a log axis: a non-positive value (e.g. an RMSE of exactly 0) is not drawn."""
    return [v if v > 0 else math.nan for v in values]


def _fmt(v: object) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        if v.is_integer() and abs(v) < 1e12:  # a rate, a resolution: whole numbers as such
            return str(int(v))
        return f"{v:.3e}" if abs(v) < 1e-2 or abs(v) >= 1e5 else f"{v:g}"
    return str(v)


def _table(head: Sequence[str], body: Sequence[Sequence[object]]) -> list[str]:
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(_fmt(c) for c in row) + " |" for row in body]
    return [*lines, ""]


def file_key(key: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "_", key).strip("_")


def axis_values(rows: Sequence[Row], key: str) -> list[object]:
    """The axis' distinct values in the order they first appear (the spec's order)."""
    seen: list[object] = []
    for r in rows:
        if r[key] not in seen:
            seen.append(r[key])
    return seen


def spearman(x: Sequence[float], y: Sequence[float]) -> float:
    """Spearman's rank correlation of the finite pairs; NaN with fewer than 3 or a constant side."""
    from scipy.stats import spearmanr

    pairs = [(a, b) for a, b in zip(x, y, strict=True) if math.isfinite(a) and math.isfinite(b)]
    if len(pairs) < 3 or len({a for a, _ in pairs}) < 2 or len({b for _, b in pairs}) < 2:
        return math.nan
    return float(spearmanr([a for a, _ in pairs], [b for _, b in pairs]).statistic)


def _grid_plot(rows: Sequence[Row], key: str, layout: Layout, path: Path) -> None:
    values = axis_values(rows, key)
    numeric = all(isinstance(v, float) for v in values)
    pos = {v: (float(v) if numeric else float(i)) for i, v in enumerate(values)}  # type: ignore[arg-type]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    for ax, (metric, title) in zip(axes, METRICS, strict=True):
        for n in layout.observers:
            col = f"{n}_rmse_{metric}"
            xs = [pos[r[key]] for r in rows if r[col] is not None]
            ys = [_num(r[col]) for r in rows if r[col] is not None]
            ax.scatter(xs, _pos(ys), s=14, alpha=0.35, color=COLOURS.get(n))
            med = [float(np.median([_num(r[col]) for r in rows if r[key] == v and r[col] is not None] or [math.nan]))
                   for v in values]
            ax.plot([pos[v] for v in values], _pos(med), marker="o", color=COLOURS.get(n), label=n)
        ax.set_yscale("log")
        if numeric and min(pos.values()) > 0 and max(pos.values()) / min(pos.values()) > 20:
            ax.set_xscale("log")
        if not numeric:
            ax.set_xticks([pos[v] for v in values], [str(v) for v in values])
        ax.set_xlabel(key)
        ax.set_title(f"RMSE {title}")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("link-position RMSE [rad]")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _grid_section(rows: Sequence[Row], layout: Layout, out: Path) -> list[str]:
    lines = ["## Grid", "", f"{len(rows)} cases completed, the full factorial over "
             + ", ".join(f"`{k}`" for k in layout.grid_keys) + ".", ""]
    head = ["case", *layout.grid_keys] + [f"{n} {m}" for m, _ in METRICS for n in layout.observers] + ["certified"]
    body = [[r["case"], *(r[k] for k in layout.grid_keys)]
            + [r[f"{n}_rmse_{m}"] for m, _ in METRICS for n in layout.observers] + [r["certified"]] for r in rows]
    lines += _table(head, body)
    for key in layout.grid_keys:
        name = f"grid_{file_key(key)}.png"
        _grid_plot(rows, key, layout, out / name)
        lines += [f"### RMSE against `{key}`", "", f"![RMSE against {key}]({name})", "",
                  "Median over the other grid axes, against the true link angle [rad]:", ""]
        med = [[v] + [float(np.median([_num(r[f"{n}_rmse_true"]) for r in rows if r[key] == v]))
                      for n in layout.observers] for v in axis_values(rows, key)]
        lines += _table([key, *layout.observers], med)
    return lines


def _mc_plots(rows: Sequence[Row], layout: Layout, out: Path) -> None:
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    rng = np.random.default_rng(0)  # horizontal jitter of the dots only
    for ax, (metric, title) in zip(axes, METRICS, strict=True):
        data = [[v for r in rows if (v := _num(r[f"{n}_rmse_{metric}"])) > 0] for n in layout.observers]
        ax.boxplot(data, whis=(5, 95), showfliers=False)
        for i, (n, d) in enumerate(zip(layout.observers, data, strict=True)):
            ax.scatter(i + 1 + rng.uniform(-0.15, 0.15, len(d)), d, s=8, alpha=0.4, color=COLOURS.get(n))
        ax.set_xticks(range(1, len(layout.observers) + 1), layout.observers)
        ax.set_yscale("log")
        ax.set_title(f"RMSE {title}")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("link-position RMSE [rad] (box: quartiles, whiskers: 5-95 %)")
    fig.tight_layout()
    fig.savefig(out / "mc_distribution.png", dpi=90)
    plt.close(fig)
    for key in layout.draw_keys:
        fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
        x = [_num(r[key]) for r in rows]
        for ax, (metric, title) in zip(axes, METRICS, strict=True):
            for n in layout.observers:
                y = [_num(r[f"{n}_rmse_{metric}"]) for r in rows]
                ax.scatter(x, _pos(y), s=10, alpha=0.5, color=COLOURS.get(n), label=f"{n} (rho {spearman(x, y):+.2f})")
            ax.set_yscale("log")
            ax.set_xlabel(f"{key} [SI]")
            ax.set_title(f"RMSE {title}")
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(fontsize=7)
        axes[0].set_ylabel("link-position RMSE [rad]")
        fig.tight_layout()
        fig.savefig(out / f"mc_{file_key(key)}.png", dpi=90)
        plt.close(fig)


def _mc_section(rows: Sequence[Row], layout: Layout, out: Path) -> list[str]:
    _mc_plots(rows, layout, out)
    lines = ["## Monte Carlo", "", f"{len(rows)} samples completed; each drawn independently: "
             + ", ".join(f"`{k}`" for k in layout.draw_keys) + ".", "",
             "### Distribution", "", "![RMSE distribution](mc_distribution.png)", "",
             "Quantiles of the RMSE [rad]:", ""]
    body = []
    for metric, _ in METRICS:
        for n in layout.observers:
            v = np.array([_num(r[f"{n}_rmse_{metric}"]) for r in rows])
            v = v[np.isfinite(v)]
            body.append([n, metric, *(np.quantile(v, QUANTILES).tolist() if v.size else [math.nan] * 5)])
    lines += _table(["observer", "against", "min", "5 %", "median", "95 %", "max"], body)
    lines += ["### Sensitivity", "",
              "Spearman rank correlation of each observer's RMSE with each drawn key (+1: the RMSE grows with the "
              "value, 0: no monotonic relation), and with the key's distance from its configured value x₀ "
              "(a mismatch either way: +1, the further off the model, the larger the error):", ""]
    cols = [f"{n}_rmse_{m}" for m, _ in METRICS for n in layout.observers]
    per_col = [_sensitivities(rows, layout, c) for c in cols]
    body = [[per_col[0][i][1]] + [f"{pc[i][0]:+.2f}" for pc in per_col] for i in range(len(per_col[0]))]
    lines += _table(["of", *(c.replace("_rmse_", " ") for c in cols)], body)
    for key in layout.draw_keys:
        lines += [f"![RMSE against {key}](mc_{file_key(key)}.png)", ""]
    return lines


def _sensitivities(rows: Sequence[Row], layout: Layout, col: str) -> list[tuple[float, str]]:
    """(ρ, what) of one RMSE column against every drawn key, and against its distance from the configured x₀."""
    nominal = dict(layout.nominal)
    y = [_num(r[col]) for r in rows]
    out = []
    for key in layout.draw_keys:
        x = [_num(r[key]) for r in rows]
        out.append((spearman(x, y), f"`{key}`"))
        if key in nominal:
            out.append((spearman([abs(v - nominal[key]) for v in x], y), f"`{key}`: distance from x₀"))
    return out


def headline(rows: Sequence[Row], layout: Layout) -> list[str]:
    """The study in one table: each observer's RMSE against the true link angle over the grid (median, range) and
    the Monte Carlo samples (median, 5–95 %), and the drawn key its error follows most (Spearman's ρ)."""
    grid, mc = _ok(rows, "grid-"), _ok(rows, "mc-")
    body = []
    for n in layout.observers:
        col = f"{n}_rmse_true"
        line: list[object] = [n]
        if grid:
            g = np.array([_num(r[col]) for r in grid])
            line.append(f"{np.median(g):.2e} ({g.min():.2e} – {g.max():.2e})")
        if mc:
            m = np.array([_num(r[col]) for r in mc])
            lo, med, hi = np.quantile(m, (0.05, 0.5, 0.95))
            line.append(f"{med:.2e} ({lo:.2e} – {hi:.2e})")
            ranked = [c for c in _sensitivities(mc, layout, col) if math.isfinite(c[0])]
            rho, what = max(ranked, key=lambda c: abs(c[0])) if ranked else (math.nan, "")
            line.append(f"{what} ({rho:+.2f})" if what else "")
        body.append(line)
    head = ["observer"] + (["grid: median (min – max)"] if grid else [])
    head += ["Monte Carlo: median (5 % – 95 %)", "follows most (Spearman ρ)"] if mc else []
    return ["## Headline", "", "Link-position RMSE against the true link angle [rad]:", "", *_table(head, body)]


def write_report(rows: Sequence[Row], layout: Layout, out: Path, preamble: Sequence[str] = ()) -> Path:
    """Write ``out/report.md`` and its PNGs; returns the report's path."""
    grid, mc = _ok(rows, "grid-"), _ok(rows, "mc-")
    failed = [r for r in rows if r["error"]]
    lines = [f"# {layout.title}", "", *preamble,
             f"{len(rows)} cases: {len(grid)} grid and {len(mc)} Monte Carlo completed, {len(failed)} failed. "
             "Link-position RMSE after the first second, in rad, against the true link angle (`true`) and the load "
             "encoder (`enc`, the paper's metric).", ""]
    if grid or mc:
        lines += headline(rows, layout)
    if grid:
        lines += _grid_section(grid, layout, out)
    if mc:
        lines += _mc_section(mc, layout, out)
    if failed:
        lines += ["## Failed cases", "", *_table(["case", "error"], [[r["case"], r["error"]] for r in failed])]
    path = out / "report.md"
    path.write_text("\n".join(lines), encoding="utf-8")
    return path
