"""The figures of a falsification folder (:mod:`auvform_mj.sweeps.falsify`): ``figures/convergence.png``
(the worst value found against evaluations, each method's median and range over its seeds) and
``figures/worst_case.png`` (the worst case's paths in the plane and each follower's max |x1|)."""

from __future__ import annotations

import io
import warnings
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # headless; must precede pyplot
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from auvform_mj.outputs.runfolder import atomic_write  # noqa: E402
from auvform_mj.outputs.style import REFERENCE, vehicle_colour  # noqa: E402

FIGURES = "figures"
#: Each method's colour and line style (search solid, the random baseline dashed).
_STYLE = {"cma": ("#1f77b4", "-"), "random": ("#7f7f7f", "--")}


def _save(fig, path):  # -> Path
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120)
    plt.close(fig)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, lambda f: f.write(buf.getvalue()), binary=True)
    return path


def convergence(summary: dict, objective: Any, path: Path) -> Path:
    """Worst value found so far against evaluations: per method the median over its seeds, and the range."""
    from auvform_mj.sweeps.falsify import best_so_far

    fig, ax = plt.subplots(figsize=(7.0, 4.2), layout="constrained")
    by_method: dict[str, list[list[float]]] = {}
    for key, values in summary["history"].items():
        by_method.setdefault(key.split(":")[0], []).append(best_so_far(values, objective))
    for method, curves in by_method.items():
        n = min(len(c) for c in curves)
        y = np.array([c[:n] for c in curves], dtype=float)
        x = np.arange(1, n + 1)
        colour, style = _STYLE.get(method, ("#2ca02c", "-."))
        with warnings.catch_warnings():  # evaluations before a search's first admissible run are NaN: no point
            warnings.simplefilter("ignore", RuntimeWarning)
            med, lo, hi = np.nanmedian(y, axis=0), np.nanmin(y, axis=0), np.nanmax(y, axis=0)
        label = f"{method} (median of {len(curves)} seeds; band: their range)" if len(curves) > 1 else method
        ax.plot(x, med, color=colour, linestyle=style, label=label)
        if len(curves) > 1:
            ax.fill_between(x, lo, hi, color=colour, alpha=0.18, linewidth=0)
    ax.set_xlabel("evaluations")
    ax.set_ylabel(f"worst {objective.label} found")
    ax.set_title(f"Falsification of {summary['problem']['scenario']}: search against random sampling", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right" if objective.goal == "max" else "upper right")
    return _save(fig, path)


def worst_case(arrays: dict, title: str, path: Path) -> Path:
    """The worst case's replay (its recorded ``arrays``): the paths in the plane (desired dotted) and each
    follower's max |x1|."""
    t, eta, eta_d, x1 = arrays["t"], arrays["eta"], arrays["eta_d"], arrays["x1"]
    names, roles = [str(n) for n in arrays["names"]], [str(r) for r in arrays["roles"]]
    fig, (ax_xy, ax_e) = plt.subplots(1, 2, figsize=(11.0, 4.4), layout="constrained")
    for i, name in enumerate(names):
        c = vehicle_colour(i)
        ax_xy.plot(eta[:, i, 0], eta[:, i, 1], color=c, label=f"{name} ({roles[i]})")
        ax_xy.plot(eta_d[:, i, 0], eta_d[:, i, 1], color=c, linestyle=":", linewidth=1.0)
        ax_xy.plot(eta[0, i, 0], eta[0, i, 1], "o", color=c, markersize=4)
        if roles[i] == "follower":
            err = np.max(np.abs(x1[:, i, :]), axis=1)
            ax_e.semilogy(t, np.maximum(err, 1e-12), color=c, linestyle=("-", "--", "-.", ":")[i % 4], label=name)
    ax_xy.set_aspect("equal", adjustable="datalim")
    ax_xy.set_xlabel("x, m")
    ax_xy.set_ylabel("y, m")
    ax_xy.legend(fontsize=8)
    ax_xy.set_title("paths (dotted: desired; dot: start)", fontsize=9)
    ax_e.set_xlabel("t, s")
    ax_e.set_ylabel("max |x1| over (x, y, psi)")
    ax_e.grid(alpha=0.3, which="both")
    ax_e.legend(fontsize=8)
    ax_e.axhline(0.01, color=REFERENCE, linewidth=0.8)
    import textwrap

    fig.suptitle("\n".join(textwrap.wrap(title, 190)), fontsize=7)
    return _save(fig, path)


def draw(out: Path, problem: Any, summary: dict, worst_arrays: dict | None) -> list[Path]:
    """Both figures into ``out/figures/`` (the worst case's only where it was replayed)."""
    paths = [convergence(summary, problem.objective, out / FIGURES / "convergence.png")]
    if worst_arrays is not None and len(worst_arrays["t"]):
        paths.append(worst_case(worst_arrays, summary["verdict"], out / FIGURES / "worst_case.png"))
    return paths
