"""The paper's figures (Figs. 2-12) from recorded run folders, as PNG files.

Reads only the run folder (``scenario.toml``, ``timeseries.npz``), never the
simulator, and does not import ``mujoco``. matplotlib runs on its Agg backend,
so no display is needed. Every PNG is written whole or not at all
(:func:`auvform_mj.outputs.runfolder.atomic_write`).

Per run, into ``<run>/figures/`` (paper figure in brackets; "followers" are the
vehicles whose role is ``follower``, AUV1 and AUV2 in the paper):

=================================  ==========================================
``fig02_trajectories.png``         paths in the plane, triangle at instants [2]
``fig03_distances.png``            leader-follower distances, APF radius [3]
``fig08_position_errors.png``      ``x1 = eta - eta_d`` of the followers [8]
``fig09_velocity_errors.png``      ``x2 = eta' - eta_d'`` of the followers [9]
``fig10_control_inputs.png``       ``tau_cmd`` and ``tau_applied`` [10]
``fig11_disturbance_<name>.png``   ``d_hat`` against ``d_true``, 1st follower [11]
``fig12_disturbance_<name>.png``   the same, 2nd follower [12] (and so on)
=================================  ==========================================

Across several runs of the same formation (the paper's three initial-condition
cases), into one comparison folder: ``fig04``/``fig05`` position errors of the
1st/2nd follower and ``fig06``/``fig07`` velocity errors, one line per run
(:func:`plot_cases`).

Every time axis marks the fault onsets (the ``after`` times of
``vehicles[i].faults.events``) as dotted vertical lines.
"""

from __future__ import annotations

import io
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import matplotlib

matplotlib.use("Agg")  # headless; must precede pyplot
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from auvform_mj.outputs import runfolder  # noqa: E402
from auvform_mj.config import scenario as scenario_mod  # noqa: E402
from auvform_mj.core.reference import ApfParams  # noqa: E402

FIGURES = "figures"

#: One colour per vehicle, by position in the scenario (matplotlib's tab10), shared with the video.
VEHICLE_COLOURS = (
    "#1f77b4",
    "#ff7f0e",
    "#2ca02c",
    "#d62728",
    "#9467bd",
    "#8c564b",
    "#e377c2",
    "#7f7f7f",
    "#bcbd22",
    "#17becf",
)

#: Line styles of the runs in a comparison (Figs. 4-7): colour, dash.
CASE_STYLES = (("#000000", "-"), ("#d62728", "--"), ("#1f77b4", ":"), ("#2ca02c", "-."), ("#9467bd", (0, (5, 1, 1, 1))))

#: Dash of the k-th follower in per-run figures: the paper's followers mirror each other,
#: so solid over solid would hide one.
FOLLOWER_DASHES = ("-", "--", "-.", ":")

AXIS_NAMES = ("x", "y", r"\psi")
POSE_UNITS = ("m", "m", "rad")
VEL_UNITS = ("m/s", "m/s", "rad/s")
ACC_UNITS = ("m/s$^2$", "m/s$^2$", "rad/s$^2$")
FORCE_NAMES = (r"\tau_u", r"\tau_v", r"\tau_r")
FORCE_UNITS = ("N", "N", "N m")
DPI = 110


def vehicle_colour(i: int) -> str:
    """Hex colour of the ``i``-th vehicle (cycles after ten)."""
    return VEHICLE_COLOURS[i % len(VEHICLE_COLOURS)]


def vehicle_rgb(i: int) -> tuple[float, float, float]:
    """The ``i``-th vehicle colour as RGB in ``[0, 1]``."""
    h = vehicle_colour(i).lstrip("#")
    return tuple(int(h[k : k + 2], 16) / 255.0 for k in (0, 2, 4))


@dataclass(frozen=True)
class Run:
    """A run folder loaded for plotting.

    Attributes:
        folder: the run folder.
        name: scenario name.
        scenario: the resolved scenario (``scenario.toml``).
        t: sample times ``(T,)``, s.
        series: each recorded series ``(T, N, 3)`` by name (see ``simulation.SERIES``).
        names, roles: per vehicle, ``N`` strings.
    """

    folder: Path
    name: str
    scenario: dict
    t: np.ndarray
    series: dict
    names: list
    roles: list

    @property
    def leader(self) -> int:
        return self.roles.index("leader")

    @property
    def followers(self) -> list[int]:
        """Indices of the followers (all vehicles if there are none)."""
        f = [i for i, r in enumerate(self.roles) if r == "follower"]
        return f or list(range(len(self.names)))

    def fault_onsets(self) -> list[tuple[float, str]]:
        """Fault onsets ``(time s, label)``, one per distinct time, sorted; labels merge vehicles."""
        return fault_onsets(self.scenario)


def load_run(folder: Path) -> Run:
    """Read a run folder's scenario and time series."""
    folder = Path(folder)
    for f in (runfolder.SCENARIO, runfolder.TIMESERIES):
        if not (folder / f).is_file():
            raise FileNotFoundError(f"{folder}: not a run folder (no {f})")
    scn = scenario_mod.load(folder / runfolder.SCENARIO)
    arrays = runfolder.read_timeseries(folder)
    if len(arrays["t"]) < 2:
        raise ValueError(f"{folder}: the run recorded fewer than two samples")
    series = {k: v for k, v in arrays.items() if k not in ("t", "names", "roles")}
    return Run(
        folder=folder,
        name=scn["scenario"]["name"],
        scenario=scn,
        t=arrays["t"],
        series=series,
        names=[str(x) for x in arrays["names"]],
        roles=[str(x) for x in arrays["roles"]],
    )


def fault_onsets(scn: dict) -> list[tuple[float, str]]:
    """Distinct fault-event times of a resolved scenario with short labels.

    Returns:
        ``[(after, "yaw e=0.9"), ...]`` sorted by time; events that several
        vehicles share at one time appear once.
    """
    by_time: dict[float, list[str]] = {}
    for v in scn["vehicles"]:
        for e in v["faults"]["events"]:
            parts = []
            if "effectiveness" in e:
                parts.append(f"e={e['effectiveness']:g}")
            if "bias" in e:
                parts.append(f"bias={e['bias']:g}")
            label = f"{e['channel']} {' '.join(parts)}"
            labels = by_time.setdefault(float(e["after"]), [])
            if label not in labels:
                labels.append(label)
    return [(t, ", ".join(lbls)) for t, lbls in sorted(by_time.items())]


# ------------------------------------------------------------------- helpers
def _save(fig, path: Path) -> Path:
    """Render ``fig`` to PNG in memory, then write it atomically; closes the figure."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    plt.close(fig)
    runfolder.atomic_write(path, lambda f: f.write(buf.getvalue()), binary=True)
    return path


def _mark_faults(ax, onsets: Sequence[tuple[float, str]], t_max: float, label: bool) -> None:
    """Dotted vertical lines at the fault onsets inside ``[0, t_max]``; text on top axes only.

    A label goes right of its line, or left of it when the next onset is too
    close for the text to fit (the paper's 28 s and 30 s).
    """
    shown = [(t0, text) for t0, text in onsets if t0 <= t_max]
    for j, (t0, text) in enumerate(shown):
        ax.axvline(t0, color="0.35", lw=0.8, ls=":", zorder=0)
        if not label:
            continue
        crowded = j + 1 < len(shown) and shown[j + 1][0] - t0 < 0.04 * t_max
        ax.annotate(
            text,
            (t0, 1.0),
            xycoords=("data", "axes fraction"),
            xytext=(-2 if crowded else 2, -2),
            textcoords="offset points",
            rotation=90,
            va="top",
            ha="right" if crowded else "left",
            fontsize=7,
            color="0.3",
        )


def _zoom_window(runs: Sequence[Run], key: str = "x1") -> float:
    """End of the transient window, s: twice the time the followers' ``|x1|`` first stays
    under the scenario's settling tolerance, at least 5 s, at most the run.

    This is where the left-hand panels stop so that the fixed-time convergence is legible.
    """
    t_end, need = min(r.t[-1] for r in runs), 0.0
    for r in runs:
        tol = r.scenario["output"]["settle_tol"]
        err = np.max(np.abs(r.series[key][:, r.followers, :2]), axis=(1, 2))
        above = np.nonzero(err >= tol)[0]
        if len(above):
            need = max(need, r.t[min(above[-1] + 1, len(r.t) - 1)])
    return float(min(t_end, max(5.0, 2.0 * need)))


def _log_abs(y: np.ndarray, floor: float = 1e-9) -> np.ndarray:
    """``|y|`` for a log axis, exact zeros raised to ``floor`` (a log axis cannot show 0)."""
    return np.maximum(np.abs(y), floor)


def _time_axes(nrows: int, ncols: int, title: str, width: float = 10.0):
    fig, axes = plt.subplots(nrows, ncols, figsize=(width, 1.9 * nrows + 0.9), squeeze=False, sharex="col")
    fig.suptitle(title, fontsize=11)
    return fig, axes


# ------------------------------------------------------------------- figures
def fig_trajectories(run: Run, path: Path, instants: int = 5) -> Path:
    """Fig. 2: every vehicle's path in the plane, the formation drawn at ``instants`` times.

    The leader's reference path is dashed; each drawn formation joins the leader
    to every follower and the followers in order (the paper's triangle), with
    heading arrows on the vehicles.
    """
    eta, eta_d, t = run.series["eta"], run.series["eta_d"], run.t
    fig, ax = plt.subplots(figsize=(8.0, 6.0))
    L, F = run.leader, [i for i, r in enumerate(run.roles) if r == "follower"]
    ax.plot(eta_d[:, L, 0], eta_d[:, L, 1], color="0.5", lw=1.0, ls="--", label="leader reference", zorder=1)
    for i, name in enumerate(run.names):
        tag = f"{name} ({run.roles[i]})"
        ax.plot(eta[:, i, 0], eta[:, i, 1], color=vehicle_colour(i), lw=1.6, label=tag, zorder=2)
    span = np.ptp(eta[:, :, :2].reshape(-1, 2), axis=0).max()
    arrow = 0.06 * max(span, 1.0)
    for j, k in enumerate(np.linspace(0, len(t) - 1, instants).round().astype(int)):
        p = eta[k, :, :2]
        edges = [(L, f) for f in F] + list(zip(F[:-1], F[1:]))
        for a, b in edges:
            ax.plot(*zip(p[a], p[b]), color="0.15", lw=0.9, alpha=0.8, zorder=3)
        for i in range(len(run.names)):
            ax.plot(*p[i], marker="o", ms=5, color=vehicle_colour(i), mec="k", mew=0.6, zorder=4)
            c, s = np.cos(eta[k, i, 2]), np.sin(eta[k, i, 2])
            ax.annotate("", p[i] + arrow * np.array([c, s]), p[i], arrowprops=dict(arrowstyle="->", lw=0.8, color="k"), zorder=4)
        ax.annotate(f"t = {t[k]:.3g} s", p[L], xytext=(6, 6), textcoords="offset points", fontsize=8, zorder=5)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"Formation trajectories in the horizontal plane ({run.name})", fontsize=11)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    return _save(fig, path)


def fig_distances(run: Run, path: Path) -> Path:
    """Fig. 3: distance of each follower to the leader, m, with the APF equilibrium radius."""
    eta, t, L = run.series["eta"], run.t, run.leader
    fig, ax = plt.subplots(figsize=(9.0, 4.2))
    for k, i in enumerate(f for f in run.followers if f != L):
        d = np.linalg.norm(eta[:, i, :2] - eta[:, L, :2], axis=1)
        dash = FOLLOWER_DASHES[k % len(FOLLOWER_DASHES)]
        ax.plot(t, d, color=vehicle_colour(i), lw=1.5, ls=dash, label=f"{run.names[i]} to {run.names[L]}")
    fr = run.scenario["formation"]
    try:
        r_eq = ApfParams(fr["a"], fr["b"], fr["c"]).equilibrium_distance()
        ax.axhline(r_eq, color="0.3", lw=1.0, ls="--", label=f"APF equilibrium {r_eq:.4f} m")
    except ValueError:  # an APF without an equilibrium has no reference line to draw
        pass
    _mark_faults(ax, run.fault_onsets(), t[-1], label=True)
    ax.set_xlim(t[0], t[-1])
    ax.set_xlabel("time [s]")
    ax.set_ylabel("leader-follower distance [m]")
    ax.set_title(f"Distance between the AUVs ({run.name})", fontsize=11)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def _error_panels(
    axes,
    t_zoom: float,
    lines: Sequence[tuple[np.ndarray, np.ndarray, str, str, object]],
    names: Sequence[str],
    units: Sequence[str],
    onsets,
) -> None:
    """Fill a 3 x 2 grid: left the signal over ``[0, t_zoom]``, right ``|signal|`` (log) over the run.

    Args:
        lines: ``(t (T,), y (T, 3), label, colour, dash)`` per line.
    """
    t_end = max(float(tt[-1]) for tt, *_ in lines)
    for row in range(3):
        a0, a1 = axes[row]
        for tt, y, label, colour, dash in lines:
            m = tt <= t_zoom
            a0.plot(tt[m], y[m, row], color=colour, ls=dash, lw=1.4, label=label)
            a1.semilogy(tt, _log_abs(y[:, row]), color=colour, ls=dash, lw=1.0, label=label)
        a0.set_ylabel(f"${names[row]}$ [{units[row]}]")
        a1.set_ylabel(f"$|{names[row]}|$ [{units[row]}]")
        a0.set_xlim(0.0, t_zoom)
        a1.set_xlim(0.0, t_end)
        _mark_faults(a0, onsets, t_zoom, label=False)
        _mark_faults(a1, onsets, t_end, label=row == 0)
        for a in (a0, a1):
            a.grid(alpha=0.3)
    axes[0, 0].set_title(f"transient (first {t_zoom:.3g} s)", fontsize=9)
    axes[0, 1].set_title("whole run, magnitude (log)", fontsize=9)
    axes[-1, 0].set_xlabel("time [s]")
    axes[-1, 1].set_xlabel("time [s]")
    axes[0, 0].legend(fontsize=8, loc="best")


def fig_errors(run: Run, key: str, path: Path) -> Path:
    """Figs. 8-9: position (``key="x1"``) or velocity (``"x2"``) errors of the followers."""
    sym, units, what = ("e", POSE_UNITS, "Position") if key == "x1" else ("\\dot e", VEL_UNITS, "Velocity")
    names = [f"{sym}_{a}" for a in ("x", "y", r"\psi")]
    fig, axes = _time_axes(3, 2, f"{what} errors {key} of the followers ({run.name})")
    lines = [
        (run.t, run.series[key][:, i], run.names[i], vehicle_colour(i), FOLLOWER_DASHES[k % len(FOLLOWER_DASHES)])
        for k, i in enumerate(run.followers)
    ]
    _error_panels(axes, _zoom_window([run]), lines, names, units, run.fault_onsets())
    fig.tight_layout()
    return _save(fig, path)


def fig_controls(run: Run, path: Path) -> Path:
    """Fig. 10: body-frame command ``tau_cmd`` (solid) and delivered ``tau_applied`` (dashed).

    Left: the transient; right: the rest of the run, on its own scale (the
    start-up peak would otherwise flatten it), where the fault onsets show.
    """
    t, t_zoom = run.t, _zoom_window([run])
    fig, axes = _time_axes(3, 2, f"Control inputs of the followers ({run.name})")
    onsets = run.fault_onsets()
    late = t >= min(t_zoom, t[-1] * 0.5)
    for row in range(3):
        a0, a1 = axes[row]
        lo, hi = np.inf, -np.inf
        for i in run.followers:
            c = vehicle_colour(i)
            for key, dash, lw, tag in (("tau_cmd", "-", 1.4, "command"), ("tau_applied", "--", 1.0, "applied")):
                y = run.series[key][:, i, row]
                m = t <= t_zoom
                a0.plot(t[m], y[m], color=c, ls=dash, lw=lw, label=f"{run.names[i]} {tag}")
                a1.plot(t[late], y[late], color=c, ls=dash, lw=lw)
                lo, hi = min(lo, y[late].min()), max(hi, y[late].max())
        pad = 0.08 * (hi - lo) if hi > lo else 1.0
        a1.set_ylim(lo - pad, hi + pad)
        a0.set_xlim(0.0, t_zoom)
        a1.set_xlim(t[late][0], t[-1])
        for a in (a0, a1):
            a.set_ylabel(f"${FORCE_NAMES[row]}$ [{FORCE_UNITS[row]}]")
            a.grid(alpha=0.3)
        _mark_faults(a0, onsets, t_zoom, label=False)
        _mark_faults(a1, [o for o in onsets if o[0] >= t[late][0]], t[-1], label=row == 0)
    axes[0, 0].set_title(f"transient (first {t_zoom:.3g} s)", fontsize=9)
    axes[0, 1].set_title(f"from {t[late][0]:.3g} s", fontsize=9)
    axes[-1, 0].set_xlabel("time [s]")
    axes[-1, 1].set_xlabel("time [s]")
    axes[0, 0].legend(fontsize=7, loc="best", ncol=2)
    fig.tight_layout()
    return _save(fig, path)


def fig_disturbance(run: Run, i: int, path: Path) -> Path:
    """Figs. 11-12: vehicle ``i``'s observer estimate ``d_hat`` against the truth ``d_true``.

    Left: both signals, earth frame, acceleration units; right: the estimation
    error ``|d_hat - d_true|`` on a log axis (it should stay small through the faults).
    """
    t = run.t
    d_hat, d_true = run.series["d_hat"][:, i], run.series["d_true"][:, i]
    fig, axes = _time_axes(3, 2, f"Disturbance estimation of {run.names[i]} ({run.name})")
    onsets = run.fault_onsets()
    c = vehicle_colour(i)
    for row in range(3):
        a0, a1 = axes[row]
        a0.plot(t, d_true[:, row], color="k", lw=1.6, label="composite disturbance $d$")
        a0.plot(t, d_hat[:, row], color=c, lw=1.1, ls="--", label=r"estimate $\hat d$")
        a1.semilogy(t, _log_abs(d_hat[:, row] - d_true[:, row]), color=c, lw=0.9)
        a0.set_ylabel(f"$d_{{{AXIS_NAMES[row]}}}$ [{ACC_UNITS[row]}]")
        a1.set_ylabel(f"$|\\hat d_{{{AXIS_NAMES[row]}}} - d_{{{AXIS_NAMES[row]}}}|$ [{ACC_UNITS[row]}]")
        # The start-up estimate error (-gamma1 x2(0)) dwarfs the signal; scale the
        # left panel to the disturbance itself so the tracking is legible.
        late = t >= min(t[-1] * 0.5, 2.0)
        lo, hi = d_true[late, row].min(), d_true[late, row].max()
        pad = 0.25 * (hi - lo) if hi > lo else 0.5
        a0.set_ylim(lo - pad, hi + pad)
        for a in (a0, a1):
            a.set_xlim(t[0], t[-1])
            a.grid(alpha=0.3)
        _mark_faults(a0, onsets, t[-1], label=False)
        _mark_faults(a1, onsets, t[-1], label=row == 0)  # the log panel has room at the top
    axes[0, 0].legend(fontsize=8, loc="lower left")
    axes[0, 1].set_title("estimation error (log)", fontsize=9)
    axes[-1, 0].set_xlabel("time [s]")
    axes[-1, 1].set_xlabel("time [s]")
    fig.tight_layout()
    return _save(fig, path)


# --------------------------------------------------------------- entry points
def plot_run(folder: Path | Run, out: Path | None = None) -> list[Path]:
    """Write the per-run figures (Figs. 2, 3, 8-12) of a run folder.

    Args:
        folder: the run folder (or a :class:`Run` already loaded from it).
        out: where to write them (default ``<folder>/figures/``).

    Returns:
        The PNG paths written, in figure order.
    """
    run = folder if isinstance(folder, Run) else load_run(folder)
    out = Path(out) if out is not None else run.folder / FIGURES
    paths = [
        fig_trajectories(run, out / "fig02_trajectories.png"),
        fig_distances(run, out / "fig03_distances.png"),
        fig_errors(run, "x1", out / "fig08_position_errors.png"),
        fig_errors(run, "x2", out / "fig09_velocity_errors.png"),
        fig_controls(run, out / "fig10_control_inputs.png"),
    ]
    for k, i in enumerate(run.followers):
        paths.append(fig_disturbance(run, i, out / f"fig{11 + k:02d}_disturbance_{run.names[i]}.png"))
    return paths


def comparable(runs: Sequence[Run]) -> bool:
    """True when the runs are two or more runs of the same followers (the cases of Figs. 4-7)."""
    if len(runs) < 2:
        return False
    key = [runs[0].names[i] for i in runs[0].followers]
    return all([r.names[i] for i in r.followers] == key for r in runs[1:])


def default_cases_folder(folders: Sequence[Path], runs: Sequence[Run]) -> Path:
    """Where :func:`plot_cases` writes by default: ``paper_figures/`` beside the runs for the
    paper's three cases, ``comparison_figures/`` otherwise (beside = the runs' common parent)."""
    parent = Path(os.path.commonpath([str(Path(f).resolve().parent) for f in folders]))
    names = sorted(r.name for r in runs)
    return parent / ("paper_figures" if names == ["paper_case1", "paper_case2", "paper_case3"] else "comparison_figures")


def plot_cases(runs: Sequence[Run], out: Path) -> list[Path]:
    """Figs. 4-7: each follower's position and velocity errors, one line per run.

    The paper numbers the first two followers' figures (4 and 5 position, 6 and 7
    velocity); further followers get the same figures without a number.

    Args:
        runs: loaded runs with the same followers (:func:`comparable`).
        out: the folder to write into.

    Returns:
        The PNG paths written.
    """
    if not comparable(runs):
        raise ValueError("the runs do not share the same followers")
    out = Path(out)
    ref = runs[0]
    labels = [r.name for r in runs]
    t_zoom = _zoom_window(runs)
    paths = []
    onsets = sorted({o for r in runs for o in r.fault_onsets()})
    for key, first, sym, units, what in (("x1", 4, "e", POSE_UNITS, "Position"), ("x2", 6, "\\dot e", VEL_UNITS, "Velocity")):
        names = [f"{sym}_{a}" for a in ("x", "y", r"\psi")]
        for k, i in enumerate(ref.followers):
            name = ref.names[i]
            stem = f"fig{first + k:02d}_" if k < 2 else ""
            fig, axes = _time_axes(3, 2, f"{what} errors of {name} under different initial conditions")
            lines = []
            for j, r in enumerate(runs):
                colour, dash = CASE_STYLES[j % len(CASE_STYLES)]
                lines.append((r.t, r.series[key][:, r.names.index(name)], labels[j], colour, dash))
            _error_panels(axes, t_zoom, lines, names, units, onsets)
            fig.tight_layout()
            paths.append(_save(fig, out / f"{stem}{what.lower()}_errors_{name}_cases.png"))
    return paths


def plot_folders(folders: Sequence[Path], cases_out: Path | None = None) -> tuple[list[Path], list[Path]]:
    """Figures for each run folder, plus the comparison figures when the runs compare.

    Returns:
        ``(per-run PNGs, comparison PNGs)``; the second list is empty for a single run
        or runs of different formations.
    """
    runs = [load_run(f) for f in folders]
    per_run = [p for r in runs for p in plot_run(r)]
    if not comparable(runs):
        return per_run, []
    out = Path(cases_out) if cases_out is not None else default_cases_folder(folders, runs)
    return per_run, plot_cases(runs, out)
