"""PNG figures of simulated standing starts, in the style of the paper's Figures 1 to 5, and histograms.

Every function takes recorded traces of single cars, as returned by
:meth:`gen.sim.simulate.Trace.car` (1-D arrays keyed by channel, with ``t`` [s]), and
returns the PNG bytes. Rendering uses matplotlib's Agg canvas without pyplot (no
global state) and writes no timestamp or software tag in the PNG metadata, so
the same traces always give the same bytes.

=========  =====================================================================
figure     what it shows (paper, section 1 and 4)
=========  =====================================================================
Figure 1   proposed (optimal) against standard: engine and gearbox speeds of both
Figure 2   predicted engine speed omega_hat, delayed CAN engine speed, gearbox speed
Figure 3   Figure 2 zoomed on the optimal phase
Figure 4   slip y1 against the optimal trajectory y1*(t), with the no-reopening
           (manual, phase 1 only) slip dotted
Figure 5   engine torque estimate, clutch torque command, estimated clutch torque
=========  =====================================================================
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from gen.codegen.layout import Phase

Car = Mapping[str, np.ndarray]

#: Phase of the optimal trajectory in the controller's phase output.
#: Size of every figure [inch] and its resolution [dot per inch].
FIGSIZE = (7.0, 4.2)
DPI = 100


def _figure(nrows: int = 1, height: float | None = None) -> tuple[Any, list[Any]]:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(FIGSIZE[0], height or FIGSIZE[1]), dpi=DPI)
    FigureCanvasAgg(fig)
    axes = [fig.add_subplot(nrows, 1, i + 1) for i in range(nrows)]
    return fig, axes


def png(fig: Any) -> bytes:
    """The figure as PNG bytes, without timestamp or software metadata (deterministic)."""
    buf = io.BytesIO()
    fig.tight_layout()
    # The titles (which name the vehicle and its SHA-256) also go into the PNG's Title text chunk.
    titles = [t for t in (fig._suptitle.get_text() if fig._suptitle else "",
                          *(ax.get_title() for ax in fig.axes)) if t]
    fig.savefig(buf, format="png", metadata={"Software": None, "Title": " / ".join(titles)})
    return buf.getvalue()


def optimal_window(car: Car) -> tuple[float, float] | None:
    """(first, last) time [s] of the controller's phase 2 (optimal trajectory); None when never reached."""
    idx = np.flatnonzero(np.asarray(car["phase"]) == Phase.OPTIMAL)
    if idx.size == 0:
        return None
    t = car["t"]
    return float(t[idx[0]]), float(t[idx[-1]])


def lock_time(car: Car) -> float | None:
    """First time [s] the clutch is locked in the trace, None when it never is."""
    idx = np.flatnonzero(np.asarray(car["locked"]) > 0.5)
    return None if idx.size == 0 else float(car["t"][idx[0]])


def _shade_optimal(ax: Any, car: Car) -> None:
    win = optimal_window(car)
    if win is not None:
        ax.axvspan(*win, color="0.9", zorder=0, label="optimal phase")


def _end_time(cars: Sequence[Car], after_lock: float = 0.6) -> float:
    """A common time axis end [s]: the last lock-up plus ``after_lock``, within the recorded span."""
    ends = []
    for car in cars:
        tl = lock_time(car)
        ends.append(float(car["t"][-1]) if tl is None else tl + after_lock)
    return min(max(ends), max(float(c["t"][-1]) for c in cars))


def _fit_y(ax: Any, cars: Sequence[Car], keys: Sequence[str], xlim: tuple[float, float],
           floor: float | None = None) -> None:
    """Y limits [unit of the channels] that fit ``keys`` of ``cars`` within the time span ``xlim`` [s]."""
    vals = []
    for car in cars:
        inside = (car["t"] >= xlim[0]) & (car["t"] <= xlim[1])
        vals += [np.asarray(car[k], dtype=float)[inside] for k in keys]
    v = np.concatenate(vals) if vals else np.zeros(0)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return
    lo, hi = float(v.min()), float(v.max())
    if floor is not None:
        lo = min(lo, floor)
    pad = 0.06 * (hi - lo) + 1.0
    ax.set_ylim(lo - pad, hi + pad)


def _finish(ax: Any, title: str, ylabel: str, xlim: tuple[float, float]) -> None:
    ax.set_xlim(*xlim)
    ax.set_xlabel("time t [s]")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(True, linewidth=0.4, alpha=0.6)
    ax.legend(fontsize=8, loc="best")


def figure1(optimal: Car, standard: Car, title: str = "") -> bytes:
    """Figure 1: engine and gearbox speeds [rad/s] of the proposed and the standard strategy on one plot."""
    fig, (ax,) = _figure()
    t_end = _end_time([optimal, standard])
    ax.plot(optimal["t"], optimal["omega_e"], color="C0", label=r"$\omega_e$ optimal")
    ax.plot(optimal["t"], optimal["omega_g"], color="C0", linestyle="--", label=r"$\omega_g$ optimal")
    ax.plot(standard["t"], standard["omega_e"], color="C3", label=r"$\omega_e$ standard")
    ax.plot(standard["t"], standard["omega_g"], color="C3", linestyle="--", label=r"$\omega_g$ standard")
    for car, color in ((optimal, "C0"), (standard, "C3")):
        tl = lock_time(car)
        if tl is not None:
            ax.axvline(tl, color=color, linewidth=0.8, linestyle=":")
    _fit_y(ax, [optimal, standard], ["omega_e", "omega_g"], (0.0, t_end), floor=0.0)
    _finish(ax, f"Figure 1 - proposed against standard strategy {title}".rstrip(), "speed [rad/s]", (0.0, t_end))
    return png(fig)


def _speeds(ax: Any, car: Car) -> None:
    ax.plot(car["t"], car["engine_speed_pred"], color="C0", label=r"$\hat\omega_e$ predicted")
    ax.plot(car["t"], car["engine_speed_can"], color="C1", drawstyle="steps-post",
            label=r"$\omega_{eCAN}$ delayed CAN")
    ax.plot(car["t"], car["omega_g"], color="C2", label=r"$\omega_g$ gearbox")
    ax.plot(car["t"], car["omega_e"], color="0.4", linewidth=0.8, linestyle="--",
            label=r"$\omega_e$ true (plant)")


def figure2(optimal: Car, title: str = "") -> bytes:
    """Figure 2: predicted engine speed, delayed CAN engine speed and gearbox speed [rad/s] of a launch."""
    fig, (ax,) = _figure()
    _shade_optimal(ax, optimal)
    _speeds(ax, optimal)
    span = (0.0, _end_time([optimal]))
    _fit_y(ax, [optimal], ["engine_speed_can", "omega_g", "omega_e"], span, floor=0.0)
    _finish(ax, f"Figure 2 - engine speed estimate and CAN view {title}".rstrip(), "speed [rad/s]", span)
    return png(fig)


def figure3(optimal: Car, title: str = "", margin: float = 0.1) -> bytes:
    """Figure 3: Figure 2 zoomed on the optimal phase, ``margin`` [s] either side."""
    fig, (ax,) = _figure()
    win = optimal_window(optimal)
    lo, hi = (0.0, _end_time([optimal])) if win is None else (win[0] - margin, win[1] + margin)
    _shade_optimal(ax, optimal)
    _speeds(ax, optimal)
    _fit_y(ax, [optimal], ["engine_speed_pred", "engine_speed_can", "omega_g", "omega_e"], (lo, hi))
    _finish(ax, f"Figure 3 - detail of the optimal phase {title}".rstrip(), "speed [rad/s]", (lo, hi))
    return png(fig)


def figure4(optimal: Car, manual: Car, title: str = "", margin: float = 0.1) -> bytes:
    """Figure 4: slip y1 [rad/s] against the optimal trajectory y1*(t), the no-reopening slip dotted."""
    fig, (ax,) = _figure()
    win = optimal_window(optimal)
    lo, hi = (0.0, _end_time([optimal, manual])) if win is None else (win[0] - margin, win[1] + margin)
    ax.plot(optimal["t"], optimal["y1_ref"], color="k", linewidth=1.6, label=r"optimal trajectory $y_1^*(t)$")
    ax.plot(optimal["t"], optimal["slip"], color="C0", linestyle="-.", label=r"slip $y_1$ (optimal, measured)")
    ax.plot(manual["t"], manual["slip"], color="C3", linestyle=":", linewidth=1.6,
            label=r"slip without reopening (manual)")
    ax.axhline(0.0, color="0.5", linewidth=0.6)
    _fit_y(ax, [optimal, manual], ["y1_ref", "slip"], (lo, hi), floor=0.0)
    _finish(ax, f"Figure 4 - slip against the optimal trajectory {title}".rstrip(), r"slip $y_1$ [rad/s]", (lo, hi))
    return png(fig)


def figure5(optimal: Car, title: str = "") -> bytes:
    """Figure 5: engine torque estimate, clutch torque command and estimated clutch torque [N m]."""
    fig, (ax,) = _figure()
    _shade_optimal(ax, optimal)
    ax.plot(optimal["t"], optimal["engine_torque_can"], color="C1", drawstyle="steps-post",
            label=r"$\bar\Gamma_e$ engine torque estimate (CAN)")
    ax.plot(optimal["t"], optimal["clutch_cmd"], color="C0", drawstyle="steps-post",
            label=r"$\Gamma_c$ clutch torque command")
    ax.plot(optimal["t"], optimal["clutch_torque_est"], color="C2", label=r"$\hat\Gamma_c$ estimated clutch torque")
    ax.plot(optimal["t"], optimal["clutch_torque"], color="0.4", linewidth=0.8, linestyle="--",
            label=r"$\Gamma_c$ transmitted (plant)")
    span = (0.0, _end_time([optimal]))
    # Fitted to the physical torques: the estimate's start-up transient (observer initialised
    # at zero against the idle speed) may leave the frame.
    _fit_y(ax, [optimal], ["engine_torque_can", "clutch_torque", "clutch_cmd"], span, floor=0.0)
    _finish(ax, f"Figure 5 - torques {title}".rstrip(), "torque [N m]", span)
    return png(fig)


def paper_figures(optimal: Car, standard: Car, manual: Car, title: str = "",
                  prefix: str = "") -> dict[str, bytes]:
    """The five figures of one scenario: {``prefix`` + ``figN_<what>.png``: PNG bytes}."""
    return {
        f"{prefix}fig1_speeds_optimal_vs_standard.png": figure1(optimal, standard, title),
        f"{prefix}fig2_engine_speed_estimate.png": figure2(optimal, title),
        f"{prefix}fig3_optimal_phase_detail.png": figure3(optimal, title),
        f"{prefix}fig4_slip_vs_optimal_trajectory.png": figure4(optimal, manual, title),
        f"{prefix}fig5_torques.png": figure5(optimal, title),
    }


def histograms(samples: Mapping[str, Mapping[str, np.ndarray]], quantities: Mapping[str, str],
               title: str = "") -> bytes:
    """One panel per quantity, the strategies' histograms overlaid.

    ``samples[strategy][quantity]``: the values of the cars that locked without stall;
    ``quantities``: {quantity: axis label with unit}.
    """
    n = len(quantities)
    fig, axes = _figure(n, height=2.6 * n)
    for ax, (q, label) in zip(axes, quantities.items(), strict=True):
        allv = np.concatenate([np.asarray(v[q], dtype=float) for v in samples.values()])
        allv = allv[np.isfinite(allv)]
        bins = np.linspace(allv.min(), allv.max(), 41) if allv.size and allv.max() > allv.min() else 20
        for i, (name, v) in enumerate(samples.items()):
            vals = np.asarray(v[q], dtype=float)
            vals = vals[np.isfinite(vals)]
            ax.hist(vals, bins=bins, histtype="stepfilled", alpha=0.35, color=f"C{i}",
                    edgecolor=f"C{i}", label=f"{name} ({vals.size} cars)")
        ax.set_xlabel(label)
        ax.set_ylabel("cars")
        ax.grid(True, linewidth=0.4, alpha=0.6)
        ax.legend(fontsize=8)
    if title:
        axes[0].set_title(title, fontsize=10)
    return png(fig)
