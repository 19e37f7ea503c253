"""The paper's figures (Figs. 5–14) from run logs: one set per case study and preset, all controllers overlaid.

Plots show altitude-up z, as the paper does; the data stay NED.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only; never needs a display
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from quadsil_common.metrics import wrap_pi  # noqa: E402

COLORS = {"adaptive": "tab:blue", "nonadaptive": "tab:orange", "pid": "tab:green", "se3": "tab:red"}
LABELS = {"adaptive": "adaptive (paper)", "nonadaptive": "non-adaptive", "pid": "PID", "se3": "SE(3) geometric"}
# The paper's figure numbers: case 1 = Figs. 5-9, case 2 = Figs. 10-14.
FIG_BASE = {"case1": 5, "case2": 10}


POS_AXES = ("x", "y", "z (up)")
ATT_AXES = ("φ", "θ", "ψ")


def _up(p_ned: np.ndarray) -> np.ndarray:
    q = np.array(p_ned, float)
    q[:, 2] = -q[:, 2]
    return q


def save_figure(fig, path: Path) -> Path:
    """Write ``fig`` as a PNG at ``path`` and free it."""
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def equal_axes(ax, points: np.ndarray) -> None:
    """Same scale on the three axes of a 3D ``ax`` around ``points`` (N, 3).

    Else matplotlib stretches each axis to its data: centimetres of east error fill as much width as 20 m north."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    half = max(float(np.max(hi - lo)) / 2.0, 0.5) * 1.1
    for centre, setter in zip((lo + hi) / 2.0, (ax.set_xlim, ax.set_ylim, ax.set_zlim), strict=True):
        setter(centre - half, centre + half)
    ax.set_box_aspect((1.0, 1.0, 1.0))  # equal limits only look equal in a cubic box (the default is 4:4:3)


def path_3d(ref_up: np.ndarray, flown: list[tuple[np.ndarray, str]], title: str):
    """The 3D path figure (the paper's Figs. 5 / 10): the reference dashed, one line per (points, kind); z up.

    The axes share one scale around the reference (a diverged run is cut at the box rather than shrink the rest).
    Returns (figure, axes)."""
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    ax.plot(ref_up[:, 0], ref_up[:, 1], ref_up[:, 2], "k--", lw=1.2, label="reference $P_d$")
    for p, kind in flown:
        ax.plot(p[:, 0], p[:, 1], p[:, 2], color=COLORS.get(kind), lw=1.0, label=LABELS.get(kind, kind),
                axlim_clip=True)  # a diverged run is cut at the box, not drawn across the figure
    ax.set_xlabel("x north [m]")
    ax.set_ylabel("y east [m]")
    ax.set_zlabel("z up [m]")
    ax.set_title(title)
    ax.legend(loc="upper left", fontsize=8)
    equal_axes(ax, ref_up)
    return fig, ax


def error_panels(curves: list[tuple[np.ndarray, np.ndarray, str]], axes: tuple[str, ...], unit: str, title: str,
                 xlabel: str = "t [s]"):
    """Three stacked tracking-error plots (Figs. 6-7 / 11-12), one line per (t, error rows (N, 3), kind)."""
    fig, axs = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for t, e, kind in curves:
        for i in range(3):
            axs[i].plot(t, e[:, i], color=COLORS.get(kind), lw=0.9, label=LABELS.get(kind, kind))
    for i, name in enumerate(axes):
        axs[i].set_ylabel(f"e_{name} [{unit}]")
    axs[0].legend(fontsize=8)
    axs[0].set_title(title)
    axs[-1].set_xlabel(xlabel)
    return fig


def moving_mean(t: np.ndarray, y: np.ndarray, window_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(t, y) averaged over a centred window of ``window_s`` (the samples' own spacing); only full windows.

    A NaN sample (a record missing from a recording) is left out of its windows' means; a window of NaN only
    is NaN."""
    if len(t) < 2:
        return t, y
    w = max(1, int(round(window_s / float(np.median(np.diff(t))))))
    if w > len(y):
        return t[:0], y[:0]
    gap = np.isnan(y)
    if gap.any():
        n = np.convolve(~gap, np.ones(w), mode="valid")
        with np.errstate(invalid="ignore", divide="ignore"):
            ym = np.convolve(np.where(gap, 0.0, y), np.ones(w), mode="valid") / n
    else:
        ym = np.convolve(y, np.ones(w) / w, mode="valid")
    start = (w - 1) // 2
    return t[start:start + len(ym)], ym


def paper_figures(runs: list, out_dir: Path, tag: str) -> list[Path]:
    """Write the five figures for runs of one case (same preset/scenario); returns the paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    case = runs[0].case
    base = FIG_BASE.get(case, 0)
    paths = []

    def save(fig, n, what):
        paths.append(save_figure(fig, out_dir / f"fig{base + n:02d}_{case}_{what}_{tag}.png"))

    # 3D path (Figs. 5 / 10)
    fig, _ax = path_3d(_up(runs[0].log["p_d"]), [(_up(r.log["p"]), r.kind) for r in runs],
                       f"{case}: 3D trajectory ({tag})")
    save(fig, 0, "3d")

    # position errors (Figs. 6 / 11)
    pos = [(r.log["t_s"], _up(r.log["p"]) - _up(r.log["p_d"]), r.kind) for r in runs]
    save(error_panels(pos, POS_AXES, "m", f"{case}: position tracking error ({tag})"), 1, "pos_err")

    # attitude errors (Figs. 7 / 12)
    att = [(r.log["t_s"], np.degrees(wrap_pi(r.log["euler"] - r.log["euler_d"])), r.kind) for r in runs]
    save(error_panels(att, ATT_AXES, "deg", f"{case}: attitude tracking error ({tag})"), 2, "att_err")

    # adaptive estimates (Figs. 8 / 13), against the true lumped η and ζ where the log has them (the offline loop)
    fig, axs = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for r in runs:
        if r.kind != "adaptive":
            continue
        t = r.log["t_s"]
        for i, c in enumerate(("x", "y", "z")):
            for ax, est, true, sym in ((axs[0], "eta_hat", "eta_true", "η"), (axs[1], "zeta_hat", "zeta_true", "ζ")):
                ax.plot(t, r.log[est][:, i], color=f"C{i}", lw=0.9, label=f"{sym}̂_{c}")
                if true in r.log and len(r.log[true]):
                    tm, ym = moving_mean(t, r.log[true][:, i], 1.0)
                    ax.plot(tm, ym, color=f"C{i}", lw=0.8, ls="--", label=f"{sym}_{c} (true, 1 s mean)")
    axs[0].set_ylabel("η̂, η [m/s²]")
    axs[1].set_ylabel("ζ̂, ζ [rad/s²]")
    axs[0].legend(fontsize=8)
    axs[1].legend(fontsize=8)
    axs[0].set_title(f"{case}: adaptive estimates, adaptive controller ({tag})")
    axs[-1].set_xlabel("t [s]")
    save(fig, 3, "estimates")

    # thrust and torques (Figs. 9 / 14)
    fig, axs = plt.subplots(4, 1, figsize=(8, 8), sharex=True)
    for r in runs:
        kw = dict(color=COLORS.get(r.kind), lw=0.8, label=LABELS.get(r.kind, r.kind))
        axs[0].plot(r.log["t_s"], r.log["thrust_n"], **kw)
        for i in range(3):
            axs[i + 1].plot(r.log["t_s"], r.log["torque_nm"][:, i], **kw)
    axs[0].set_ylabel("T [N]")
    for i in range(3):
        axs[i + 1].set_ylabel(f"τ{i + 1} [N·m]")
    axs[0].legend(fontsize=8)
    axs[0].set_title(f"{case}: total thrust and torques ({tag})")
    axs[-1].set_xlabel("t [s]")
    save(fig, 4, "thrust_torque")
    return paths
