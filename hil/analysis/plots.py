"""PNG plots of a replay in the manner of the paper's Figures 5–7 (matplotlib, Agg backend, no display).

- ``trajectory.png``: the link angle θl(t) from the load encoder (and the truth) with every estimate.
- ``zoom.png``: two enlarged windows (around 1.2 s and 6.2 s, or at 12 % and 62 % of a shorter log), drawn
  relative to the true link angle (else the encoder) so that µrad differences show.
- ``error.png``: the estimation error θ̂l − θl over time against the encoder (and against the truth), in arcsec:
  proposed against conventional as in the paper's figures, the other observers (rigid, luenberger) in a panel of
  their own beside it, on a scale of their own.
- ``lateness.png``: wake lateness and compute time of every cycle of the run, in µs, each with the period drawn
  as a line; a lockstep run has no lateness panel (the loop does not wait: zero by construction), and says so.

The whole-run traces are drawn decimated to their pixel columns (:mod:`hil.analysis.decimate`: each column's
minimum and maximum), the enlarged windows in full.
"""

from __future__ import annotations

import multiprocessing
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from drivers.units import ARCSEC_PER_RAD
from hil.analysis.decimate import minmax
from hil.analysis.replay import ReplayResult
from hil.log.errors import LogError

COLOURS = {"proposed": "tab:red", "conventional": "tab:blue", "rigid": "tab:green", "luenberger": "tab:purple",
           "integrated": "tab:gray", "link": "tab:orange"}  # each observer's colour, in replay's and study's plots
PAPER_PAIR = ("proposed", "conventional")  # the comparison of the paper's Figures 5–7
LOCKSTEP_NOTE = "lockstep: the loop does not wait for deadlines, so its wake lateness is zero by construction (not drawn)"
_HALF_WIDTH = 0.05  # s, half the width of an enlarged window


def zoom_centres(duration: float) -> tuple[float, float]:
    """Centres of the enlarged windows: 1.2 s and 6.2 s as in the paper when the log is long enough, else 12 % and 62 %."""
    if duration >= 6.2 + 2 * _HALF_WIDTH:
        return 1.2, 6.2
    return 0.12 * duration, 0.62 * duration


def _estimates(ax: plt.Axes, a: dict[str, np.ndarray], names: tuple[str, ...], sel: np.ndarray) -> None:
    t = a["t"][sel]
    ax.plot(*minmax(t, a["encoder"][sel]), color="black", lw=2.0, label="load encoder")
    if np.isfinite(a["truth"][sel]).any():
        ax.plot(*minmax(t, a["truth"][sel]), color="grey", lw=1.0, ls=":", label="true link angle")
    for n in names:
        ax.plot(*minmax(t, a[n][sel]), color=COLOURS.get(n), lw=1.0, ls="--", label=n)


def write_plots(res: ReplayResult, out: Path) -> list[Path]:
    """Write the four PNGs into ``out``; returns their paths.

    Where the platform forks, a forked child draws ``trajectory.png``, ``zoom.png`` and ``lateness.png`` while this
    process draws ``error.png``, the largest (its four panels took 0.87 s of a 10-minute log's 1.7 s of plots; the
    other three 0.81 s together).
    """
    paths = [out / "trajectory.png", out / "zoom.png", out / "error.png", out / "lateness.png"]
    if "fork" not in multiprocessing.get_all_start_methods():
        _others(res, out)
        _error(res, out)
        return paths
    child = multiprocessing.get_context("fork").Process(target=_others, args=(res, out), name="hil-plots")
    child.start()
    try:
        _error(res, out)
    finally:
        child.join()
    if child.exitcode != 0:  # (its traceback is on stderr) one line for the command, naming the files
        raise LogError(f"{out}: drawing {paths[0].name}, {paths[1].name} and {paths[3].name} failed "
                       f"(exit code {child.exitcode})")
    return paths


def _others(res: ReplayResult, out: Path) -> None:
    _save(trajectory_figure(res), out / "trajectory.png")
    _save(zoom_figure(res), out / "zoom.png")
    _save(timing_figure(res), out / "lateness.png")


def _error(res: ReplayResult, out: Path) -> None:
    _save(error_figure(res), out / "error.png")


def trajectory_figure(res: ReplayResult) -> plt.Figure:
    """θl(t) from the load encoder (and the truth) with every estimate, the whole run decimated to its pixels."""
    a = res.series.arrays()
    fig, ax = plt.subplots(figsize=(10, 5))
    _estimates(ax, a, res.observers, np.ones(a["t"].size, dtype=bool))
    ax.set(xlabel="time [s]", ylabel="link angle θl [rad]", title=f"Link trajectory and its estimates — {res.log.name}")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right")
    return fig


def zoom_figure(res: ReplayResult) -> plt.Figure:
    """Two enlarged windows, drawn relative to the true link angle (else the encoder)."""
    a = res.series.arrays()
    names = res.observers
    # The estimates differ by µrad on a trajectory of 1 rad: enlarged, they are drawn relative to the reference
    # (the truth when there is one, else the encoder), which shows the encoder's 1-count steps and each estimate.
    truth_ok = bool(np.isfinite(a["truth"]).any())
    base = a["truth"] if truth_ok else a["encoder"]
    fig, axes = plt.subplots(1, 2, figsize=(12, 5))
    for ax, centre in zip(axes, zoom_centres(res.duration), strict=True):
        sel = np.abs(a["t"] - centre) <= _HALF_WIDTH
        t = a["t"][sel]
        ax.step(t, (a["encoder"][sel] - base[sel]) * 1e6, where="post", color="black", lw=1.5, label="load encoder")
        for n in names:
            ax.plot(t, (a[n][sel] - base[sel]) * 1e6, color=COLOURS.get(n), lw=1.0, label=n)
        ax.set(xlabel="time [s]", ylabel=f"θl − {'true link angle' if truth_ok else 'load encoder'} [µrad]",
               title=f"enlarged around {centre:.2f} s (1 count = {1e6 / res.counts_per_rad:.3f} µrad)")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    return fig


def error_figure(res: ReplayResult) -> plt.Figure:
    """θ̂l − θl [arcsec]: one row per reference (load encoder; true link angle), proposed and conventional in the
    left column (the paper's comparison), the other observers in the right one."""
    a = res.series.arrays()
    names = res.observers
    main = [n for n in PAPER_PAIR if n in names] or list(names)
    others = [n for n in names if n not in main]
    truth = bool(np.isfinite(a["truth"]).any())
    refs = [("load encoder (the paper's metric)", a["encoder"])] + ([("true link angle", a["truth"])] if truth else [])
    groups = [main] + ([others] if others else [])
    fig, axes = plt.subplots(len(refs), len(groups), figsize=(7 * len(groups), 3.6 * len(refs) + 0.6), squeeze=False,
                             sharex=True)
    for row, (title, ref) in enumerate(refs):
        for col, group in enumerate(groups):
            ax = axes[row, col]
            for n in group:
                ax.plot(*minmax(a["t"], (a[n] - ref) * ARCSEC_PER_RAD), color=COLOURS.get(n), lw=0.8, label=n)
            ax.axvspan(res.window[0], res.window[1], color="yellow", alpha=0.08, label="scored window")
            what = " vs ".join(group) if col == 0 else "other observers: " + ", ".join(group)
            ax.set(ylabel="θ̂l − θl [arcsec]", title=f"{what} — error against the {title}")
            ax.grid(True, alpha=0.3)
            ax.legend(loc="upper right", fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    return fig


def timing_figure(res: ReplayResult) -> plt.Figure:
    """Wake lateness (not for lockstep runs) and compute time per cycle [µs], the period drawn on each."""
    late = np.asarray(res.loop.late_us_series)
    comp = np.asarray(res.loop.compute_us_series)
    k = np.arange(comp.size) / res.rate
    period = 1e6 / res.rate
    panels = ["compute"] if res.lockstep else ["late", "compute"]
    fig, axes = plt.subplots(len(panels), 1, figsize=(10, 3 * len(panels) + 0.6), sharex=True, squeeze=False)
    title = f"loop timing — {res.loop.cycles} cycles, {res.loop.missed} missed"
    for ax, panel in zip(axes[:, 0], panels, strict=True):
        if panel == "late":
            ax.plot(*minmax(k, late), lw=0.6, color="tab:orange")
            ax.axhline(period, color="red", ls="--", lw=0.8, label=f"one period, {period:.0f} µs (missed beyond)")
            ax.set(ylabel="wake lateness [µs]")
        else:
            ax.plot(*minmax(k, comp), lw=0.6, color="tab:blue")
            ax.axhline(period, color="red", ls="--", lw=0.8, label=f"the period, {period:.0f} µs")
            ax.set(ylabel="compute time [µs]")
        ax.legend(loc="upper right", fontsize=8)
        ax.grid(True, alpha=0.3)
    if res.lockstep:
        axes[0, 0].set_title(f"{title}\n{LOCKSTEP_NOTE}", fontsize=10)
    else:
        axes[0, 0].set_title(title)
    axes[-1, 0].set_xlabel("time [s]")
    return fig


def _save(fig: plt.Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
