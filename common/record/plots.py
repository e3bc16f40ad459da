"""Figures of a run from its telemetry logs: relative poses, operator vs environment wrench, delay.

The figures follow paper A: relative poses of master and slave over time (Figs. 3, 5) and the
operator's force against the environment's (Fig. 4), plus a histogram of one-way link delay.
Poses are ``g_co``, the target seen from each robot's camera frame (OpenCV axes): ``p_co`` in m,
the rotation vector ``zeta_co`` in rad; forces in N, torques in N m; time is each node's sim
time ``t`` in s.

matplotlib is imported inside the functions and drives an Agg canvas per figure, so importing
this module, or ``common``, neither loads matplotlib nor touches pyplot's global state.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from zenoh_teleop.common.record.run_caption import read_run_caption
from zenoh_teleop.common.record.telemetry import TelemetryLog, read_telemetry

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

DPI = 150
_COLORS = {"master": "tab:blue", "slave": "tab:orange"}
_TRUE_COLORS = {"master": "midnightblue", "slave": "saddlebrown"}
_AXES = "xyz"
_MAX_BINS = 80
# Smallest y span drawn per unit: a near-constant series (an axis that does not move) is
# shown flat in a readable range, not autoscaled into its numerical noise.
_MIN_SPAN = {"m": 0.02, "rad": 0.02, "N": 0.5, "N m": 0.05}


def _figure(figsize: tuple[float, float]) -> Figure:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, out: Path, title: str, caption: str) -> Path:
    """Title the figure (``title``, then the run's ``caption`` line) and write the PNG with
    both in its ``Title`` metadata."""
    fig.suptitle(f"{title}\n{caption}" if caption else title)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    full = f"{title} | {caption}" if caption else title
    fig.savefig(out, dpi=DPI, metadata={"Title": full})
    fig.clear()  # no pyplot registry holds it; clearing frees the artists at once
    return out


def _series(log: TelemetryLog, name: str, axis: int) -> tuple[np.ndarray, np.ndarray] | None:
    """(t, component ``axis`` of vector column ``name``), or None if the log lacks it."""
    t = log.columns.get("t")
    values = log.columns.get(name)
    if t is None or values is None or values.ndim != 2 or values.shape[1] <= axis:
        return None
    if values.dtype == object:
        return None
    return t, values[:, axis]


def _keep_min_span(ax: Axes, min_span: float) -> None:
    """Widen the y range around its centre to at least ``min_span`` (data units)."""
    lo, hi = ax.get_ylim()
    if hi - lo < min_span:
        mid = 0.5 * (lo + hi)
        ax.set_ylim(mid - 0.5 * min_span, mid + 0.5 * min_span)


def _no_data(ax: Axes, text: str = "no data") -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, color="gray")


def _grid_of_vectors(
    fig: Figure,
    logs: Sequence[tuple[str, str, TelemetryLog]],
    rows: Sequence[tuple[str, str, str]],
    truth: bool,
) -> None:
    """Panels x, y, z per (column, TeX symbol, unit); one line per (role, label, log).

    With ``truth``, the ``<column>_true`` series is drawn dashed and thin above the estimates
    so that a noisy estimate does not hide it.
    """
    axes = fig.subplots(len(rows), 3, sharex=True, squeeze=False)
    for r, (column, symbol, unit) in enumerate(rows):
        for a in range(3):
            ax = axes[r, a]
            plotted = False
            for role, label, log in logs:
                series = _series(log, column, a)
                if series is not None:
                    ax.plot(*series, color=_COLORS.get(role), lw=1.4, alpha=0.85, label=label)
                    plotted = True
            for role, label, log in logs if truth else ():
                true = _series(log, f"{column}_true", a)
                if true is not None:
                    ax.plot(
                        *true,
                        color=_TRUE_COLORS.get(role),
                        lw=0.9,
                        ls="--",
                        label=f"{label} (true)",
                    )
                    plotted = True
            if not plotted:
                _no_data(ax)
            else:
                _keep_min_span(ax, _MIN_SPAN.get(unit, 0.0))
            sub = symbol.rpartition("_")[2] if "_" in symbol else ""
            base = symbol.partition("_")[0]
            index = f"{sub},{_AXES[a]}" if sub else _AXES[a]
            ax.set_ylabel(f"${base}_{{{index}}}$ [{unit}]")
            ax.grid(True, alpha=0.3)
            if r == len(rows) - 1:
                ax.set_xlabel("time t [s]")
    handles, labels = [], []
    for ax in axes.flat:  # a panel may hold a line another lacks
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            if label not in labels:
                handles.append(handle)
                labels.append(label)
    if handles:
        fig.legend(handles, labels, loc="outside lower center", ncols=min(4, len(labels)))


def plot_poses(master: TelemetryLog, slave: TelemetryLog, out: Path, caption: str = "") -> Path:
    """Relative pose ``g_co`` of master and slave: p_co x, y, z (m) and zeta_co x, y, z (rad).

    Estimates are solid, ground truth dashed and thin. Returns ``out`` (PNG, 150 dpi).
    """
    fig = _figure((12.0, 6.5))
    _grid_of_vectors(
        fig,
        [("master", "master", master), ("slave", "slave", slave)],
        [("p_co", "p_co", "m"), ("zeta_co", r"\zeta_co", "rad")],
        truth=True,
    )
    title = "Relative pose of the target in each camera frame: estimate vs truth"
    return _save(fig, out, title, caption)


def plot_forces(master: TelemetryLog, slave: TelemetryLog, out: Path, caption: str = "") -> Path:
    """The operator's wrench f_op (master ``f_ext``, ``tau_ext``) against f_en, the wrench the
    slave exerts on the environment (``−f_ext`` of the slave), per axis, as paper A's Fig. 4:
    in a steady contact f_en = f_op (Corollaries 1, 3). Camera frame of each robot."""
    cols = slave.columns
    wrench_keys: tuple[str, ...] = ("f_ext", "tau_ext")
    on_environment = {k: -np.asarray(cols[k], dtype=float) for k in wrench_keys if k in cols}
    slave_en = TelemetryLog(slave.header, {**cols, **on_environment}, slave.events, slave.truncated)
    fig = _figure((12.0, 6.5))
    _grid_of_vectors(
        fig,
        [
            ("master", "f_op: operator on the master", master),
            ("slave", "f_en: slave on the environment", slave_en),
        ],
        [("f_ext", "f", "N"), ("tau_ext", r"\tau", "N m")],
        truth=False,
    )
    title = (
        "Operator wrench f_op vs environment wrench f_en (paper A Fig. 4)\n"
        "sign: f_op acts on the master; f_en is the slave's on the environment "
        "(= −force on the slave), so at rest in contact f_en = f_op"
    )
    return _save(fig, out, title, caption)


def plot_link_delay(delays_ms: Mapping[str, np.ndarray], out: Path, caption: str = "") -> Path:
    """Histogram of one-way delay per direction (ms; non-finite samples are dropped)."""
    directions = list(delays_ms) or ["(no direction)"]
    fig = _figure((5.0 * len(directions), 4.0))
    axes = fig.subplots(1, len(directions), squeeze=False)[0]
    for ax, direction in zip(axes, directions, strict=True):
        values = np.asarray(delays_ms.get(direction, np.empty(0)), dtype=float).ravel()
        finite = values[np.isfinite(values)]
        ax.set_title(f"{direction} (n = {finite.size})")
        ax.set_xlabel("one-way delay [ms]")
        ax.set_ylabel("samples")
        ax.grid(True, alpha=0.3)
        if finite.size == 0:
            _no_data(ax, "no finite delay samples")
            ax.set_xticks([])
            ax.set_yticks([])
            continue
        spread = float(np.ptp(finite))
        if spread <= 1e-9 * max(1.0, float(np.abs(finite).max())):
            bins: Any = 1  # a constant delay (simulated time): "auto" cannot bin a zero range
        else:
            edges = np.histogram_bin_edges(finite, bins="auto")
            bins = edges if len(edges) <= _MAX_BINS + 1 else _MAX_BINS
        ax.hist(finite, bins=bins, color="tab:green", alpha=0.75)
        median, p99 = np.percentile(finite, [50, 99])
        ax.axvline(median, color="k", lw=1.2, label=f"median {median:.1f} ms")
        ax.axvline(p99, color="tab:red", lw=1.2, ls="--", label=f"p99 {p99:.1f} ms")
        ax.legend(loc="best")
    return _save(fig, out, "Link delay seen by the receiver (per control period)", caption)


def _peer_delay_ms(log: TelemetryLog) -> np.ndarray:
    delay = log.columns.get("peer_delay_s")
    if delay is None or delay.dtype == object:
        return np.empty(0)
    delay_ms: np.ndarray = np.asarray(delay, dtype=float) * 1e3
    return delay_ms[np.isfinite(delay_ms)]


def plot_run(run_dir: Path, compare: Sequence[Path] = ()) -> list[Path]:
    """Reads ``run_dir/telemetry/{master,slave}.msgpack``; writes poses, forces, link_delay PNGs.

    The delay of direction master -> slave is what the slave measured (its ``peer_delay_s``),
    and the reverse. Arm runs add ``arm_contact.png`` (paper B Figs. 5-6) and, with a human,
    ``tool_path.png`` (Fig. 7) with the tool paths of the ``compare`` runs beside this one's.
    Returns the paths under ``run_dir/plots``.
    """
    run_dir = Path(run_dir)
    master = read_telemetry(run_dir / "telemetry" / "master.msgpack")
    slave = read_telemetry(run_dir / "telemetry" / "slave.msgpack")
    plots = run_dir / "plots"
    delays = {
        "master → slave": _peer_delay_ms(slave),
        "slave → master": _peer_delay_ms(master),
    }
    caption = read_run_caption(run_dir)
    paths = [
        plot_poses(master, slave, plots / "poses.png", caption),
        plot_forces(master, slave, plots / "forces.png", caption),
        plot_link_delay(delays, plots / "link_delay.png", caption),
    ]
    from zenoh_teleop.common.record.avoidance_plots import plot_run_tool_path

    tool_path = plot_run_tool_path(run_dir, slave, caption, compare)  # paper B Fig. 7
    if tool_path is not None:
        paths.append(tool_path)
    if "normal_force_n" in slave.columns and "m_contact_w" in slave.columns:  # the arm slave
        from zenoh_teleop.common.record.press_plots import plot_press

        contact = plots / "arm_contact.png"
        paths.append(
            plot_press({"arm slave": slave}, float("nan"), contact, caption, "m_contact_w")
        )
    return paths
