"""PNG plots of a replay in the manner of the paper's Figures 5–7 (matplotlib, Agg backend, no display).

- ``trajectory.png``: the link angle θl(t) from the load encoder (and the truth) with every estimate.
- ``zoom.png``: two enlarged windows (around 1.2 s and 6.2 s, or at 12 % and 62 % of a shorter log), drawn
  relative to the true link angle (else the encoder) so that µrad differences show.
- ``error.png``: the estimation error θ̂l − θl over time against the encoder (and against the truth), in arcsec.
- ``lateness.png``: wake lateness and compute time of every cycle of the run, in µs.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from drivers.units import ARCSEC_PER_RAD
from hil.analysis.replay import ReplayResult

_COLOURS = {"proposed": "tab:red", "conventional": "tab:blue", "rigid": "tab:green", "luenberger": "tab:purple"}
_HALF_WIDTH = 0.05  # s, half the width of an enlarged window


def zoom_centres(duration: float) -> tuple[float, float]:
    """Centres of the enlarged windows: 1.2 s and 6.2 s as in the paper when the log is long enough, else 12 % and 62 %."""
    if duration >= 6.2 + 2 * _HALF_WIDTH:
        return 1.2, 6.2
    return 0.12 * duration, 0.62 * duration


def _estimates(ax: plt.Axes, a: dict[str, np.ndarray], names: tuple[str, ...], sel: np.ndarray) -> None:
    t = a["t"][sel]
    ax.plot(t, a["encoder"][sel], color="black", lw=2.0, label="load encoder")
    if np.isfinite(a["truth"][sel]).any():
        ax.plot(t, a["truth"][sel], color="grey", lw=1.0, ls=":", label="true link angle")
    for n in names:
        ax.plot(t, a[n][sel], color=_COLOURS.get(n), lw=1.0, ls="--", label=n)


def write_plots(res: ReplayResult, out: Path) -> list[Path]:
    """Write the four PNGs into ``out``; returns their paths."""
    a = res.series.arrays()
    names = res.observers
    everything = np.ones(a["t"].size, dtype=bool)
    paths = []

    fig, ax = plt.subplots(figsize=(10, 5))
    _estimates(ax, a, names, everything)
    ax.set(xlabel="time [s]", ylabel="link angle θl [rad]", title=f"Link trajectory and its estimates — {res.log.name}")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right")
    paths.append(_save(fig, out / "trajectory.png"))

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
            ax.plot(t, (a[n][sel] - base[sel]) * 1e6, color=_COLOURS.get(n), lw=1.0, label=n)
        ax.set(xlabel="time [s]", ylabel=f"θl − {'true link angle' if truth_ok else 'load encoder'} [µrad]",
               title=f"enlarged around {centre:.2f} s (1 count = {1e6 / res.counts_per_rad:.3f} µrad)")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    paths.append(_save(fig, out / "zoom.png"))

    truth = truth_ok
    fig, axes = plt.subplots(2 if truth else 1, 1, figsize=(10, 7 if truth else 4), squeeze=False, sharex=True)
    refs = [("load encoder (the paper's metric)", a["encoder"])] + ([("true link angle", a["truth"])] if truth else [])
    for ax, (title, ref) in zip(axes[:, 0], refs, strict=True):
        for n in names:
            ax.plot(a["t"], (a[n] - ref) * ARCSEC_PER_RAD, color=_COLOURS.get(n), lw=0.8, label=n)
        ax.axvspan(res.window[0], res.window[1], color="yellow", alpha=0.08, label="scored window")
        ax.set(ylabel="θ̂l − θl [arcsec]", title=f"estimation error against the {title}")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    axes[-1, 0].set_xlabel("time [s]")
    paths.append(_save(fig, out / "error.png"))

    late = np.asarray(res.loop.late_us_series)
    comp = np.asarray(res.loop.compute_us_series)
    k = np.arange(late.size) / res.rate
    fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    axes[0].plot(k, late, lw=0.6, color="tab:orange")
    axes[0].axhline(1e6 / res.rate, color="red", ls="--", lw=0.8, label="one period (missed beyond)")
    axes[0].set(ylabel="wake lateness [µs]", title=f"loop timing — {res.loop.cycles} cycles, "
                f"{res.loop.missed} missed")
    axes[0].legend(loc="upper right", fontsize=8)
    axes[1].plot(k, comp, lw=0.6, color="tab:blue")
    axes[1].set(xlabel="time [s]", ylabel="compute time [µs]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    paths.append(_save(fig, out / "lateness.png"))
    return paths


def _save(fig: plt.Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
