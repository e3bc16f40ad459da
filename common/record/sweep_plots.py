"""Stability maps of a sweep: cells coloured stable / undetermined / unstable, RMSE written in.

Which map a grid gets (only axes with more than one value count; the others are constants):

* one or two numeric axes: the first is x, the second (if any) y. Each combination of the
  categorical axes' values gets its own map ``stability_<value>.png`` (e.g. one per
  ``control.law``); without categorical axes there is one ``stability.png``. With one numeric
  and one categorical axis, ``stability.png`` also shows every category as a row.
* no numeric axis: one or two categorical axes as x (and y) in ``stability.png``.
* anything else (three numeric axes, three categorical ones without a numeric one, more than
  :data:`MAX_MAPS` maps): no plot; :func:`plot_stability_maps` returns an empty list.

Cells are placed by value index, so uneven value lists (``0,0.1,0.5``) still make a grid.
Numbers in the cells are ``tracking_rmse_m`` in m (3 significant digits). Grey cells have no
row yet (an interrupted sweep). Colours follow the row's ``verdict`` (``stable`` green,
``undetermined`` amber, ``unstable`` red; rows without one use ``stable``). On maps with two
axes the black line is where the linear theory's rightmost growth rate
(``theory_growth_per_s``, interpolated between cell centres) crosses zero: the stability
boundary theory predicts, to compare with the simulated cells.

matplotlib is imported inside the functions and drives an Agg canvas per figure, as in
:mod:`zenoh_teleop.common.record.plots`.
"""

from __future__ import annotations

import itertools
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from zenoh_teleop.common.config.grid import GridAxis, format_value
from zenoh_teleop.common.record.plots import DPI

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

MAX_MAPS = 50
MAX_ANNOTATED_CELLS = 600
_STABLE, _UNSTABLE, _MISSING = "#2ca02c", "#d62728", "#d9d9d9"
_UNDETERMINED = "#ff9f1c"
_STATE = {"unstable": 0.0, "undetermined": 0.5, "stable": 1.0}


@dataclass(frozen=True)
class MapLayout:
    """How a grid is drawn: cell axes, and the axes whose values split it into files."""

    x: GridAxis
    y: GridAxis | None
    split: tuple[GridAxis, ...]
    overview_y: GridAxis | None = None  # one numeric + one categorical axis: all in one map


def map_layout(axes: Sequence[GridAxis]) -> MapLayout | None:
    """The layout of the stability maps of ``axes``, or None when there is no sensible one."""
    varying = [a for a in axes if len(a.values) > 1]
    numeric = [a for a in varying if a.numeric]
    categorical = [a for a in varying if not a.numeric]
    if not varying or len(numeric) > 2:
        return None
    if not numeric:
        if len(categorical) > 2:
            return None
        return MapLayout(categorical[0], categorical[1] if len(categorical) > 1 else None, ())
    if math.prod(len(a.values) for a in categorical) > MAX_MAPS:
        return None
    overview = categorical[0] if len(numeric) == 1 and len(categorical) == 1 else None
    return MapLayout(
        numeric[0], numeric[1] if len(numeric) > 1 else None, tuple(categorical), overview
    )


def _file_part(value: Any) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", format_value(value)).strip("_") or "value"


def _figure(n_x: int, n_y: int) -> Figure:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    width = min(20.0, max(5.0, 0.6 * n_x + 2.5))
    height = min(16.0, max(2.8, 0.5 * n_y + 2.2))
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _tick(value: Any) -> str:
    return f"{value:g}" if isinstance(value, float) else format_value(value)


def _state(row: Mapping[str, Any]) -> float:
    """1 stable, 0.5 undetermined, 0 unstable, NaN no verdict."""
    verdict = row.get("verdict")
    if verdict in _STATE:
        return _STATE[str(verdict)]
    stable = row.get("stable")
    return math.nan if stable is None else (1.0 if stable else 0.0)


def _number(value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return math.nan
    return float(value)


def _cells(
    rows: Sequence[Mapping[str, Any]],
    x: GridAxis,
    y: GridAxis | None,
    fixed: Mapping[str, Any],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(state, rmse, theory growth) per cell [n_y, n_x]; state as :func:`_state`."""
    n_y = len(y.values) if y is not None else 1
    state = np.full((n_y, len(x.values)), np.nan)
    rmse = np.full_like(state, np.nan)
    growth = np.full_like(state, np.nan)
    for row in rows:
        if any(row.get(k) != v for k, v in fixed.items()):
            continue
        try:
            i = x.values.index(row.get(x.key))
            j = y.values.index(row.get(y.key)) if y is not None else 0
        except ValueError:  # a value this grid does not have
            continue
        state[j, i] = _state(row)
        rmse[j, i] = _number(row.get("tracking_rmse_m"))
        growth[j, i] = _number(row.get("theory_growth_per_s"))
    return state, rmse, growth


def _theory_contour(ax: Axes, growth: np.ndarray) -> bool:
    """The zero level of the theory's growth rate over the cells; True if one was drawn."""
    n_y, n_x = growth.shape
    if n_y < 2 or n_x < 2 or not np.all(np.isfinite(growth)):
        return False
    if not (growth.min() < 0.0 < growth.max()):
        return False
    ax.contour(np.arange(n_x), np.arange(n_y), growth, levels=[0.0], colors="black", linewidths=2.0)
    return True


def _draw(ax: Axes, state: np.ndarray, rmse: np.ndarray, x: GridAxis, y: GridAxis | None) -> None:
    from matplotlib.colors import ListedColormap

    cmap = ListedColormap([_UNSTABLE, _UNDETERMINED, _STABLE]).with_extremes(bad=_MISSING)
    ax.imshow(
        np.ma.masked_invalid(state),
        cmap=cmap,
        vmin=0.0,
        vmax=1.0,
        origin="lower",
        aspect="auto",
        interpolation="nearest",
    )
    n_y, n_x = state.shape
    if n_x * n_y <= MAX_ANNOTATED_CELLS:
        size = max(4.0, min(9.0, 160.0 / max(n_x, 2 * n_y)))
        for j in range(n_y):
            for i in range(n_x):
                if np.isnan(state[j, i]):
                    continue
                text = "–" if np.isnan(rmse[j, i]) else f"{rmse[j, i]:.3g}"
                ax.text(i, j, text, ha="center", va="center", fontsize=size, color="white")
    # white lines between cells, so neighbours of one colour stay countable
    ax.set_xticks(np.arange(n_x + 1) - 0.5, minor=True)
    ax.set_yticks(np.arange(n_y + 1) - 0.5, minor=True)
    ax.grid(which="minor", color="white", linewidth=1.5)
    ax.tick_params(which="minor", length=0)
    ax.set_xticks(range(n_x), [_tick(v) for v in x.values], rotation=90 if n_x > 10 else 0)
    ax.set_xlabel(x.key)
    if y is not None:
        ax.set_yticks(range(n_y), [_tick(v) for v in y.values])
        ax.set_ylabel(y.key)
    else:
        ax.set_yticks([])


def _legend(fig: Figure, contour: bool) -> None:
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles: list[Any] = [
        Patch(color=_STABLE, label="stable"),
        Patch(color=_UNDETERMINED, label="undetermined"),
        Patch(color=_UNSTABLE, label="unstable"),
        Patch(color=_MISSING, label="no result"),
    ]
    if contour:
        handles.append(Line2D([], [], color="black", linewidth=2.0, label="theory: growth = 0"))
    fig.legend(handles=handles, loc="outside lower center", ncols=3, fontsize=8)


def plot_stability_map(
    rows: Sequence[Mapping[str, Any]],
    x: GridAxis,
    y: GridAxis | None,
    out: Path,
    title: str,
    fixed: Mapping[str, Any] | None = None,
    caption: str = "",
) -> Path:
    """One map of the rows whose values match ``fixed``; x (and y) are grid axes. PNG path.

    ``caption``: the sweep's base scenario, law, delays and folder (a line under the title
    and the PNG's ``Title`` metadata)."""
    state, rmse, growth = _cells(rows, x, y, fixed or {})
    fig = _figure(*state.shape[::-1])
    ax = fig.subplots()
    _draw(ax, state, rmse, x, y)
    contour = y is not None and y.numeric and _theory_contour(ax, growth)
    under = f"\n{caption}" if caption else ""
    ax.set_title(f"{title}{under}\n(numbers: tracking RMSE [m])", fontsize=9)
    _legend(fig, contour)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=DPI, metadata={"Title": f"{title} | {caption}" if caption else title})
    fig.clear()
    return out


def plot_stability_maps(
    rows: Sequence[Mapping[str, Any]],
    axes: Sequence[GridAxis],
    out_dir: Path,
    scenario: str,
    caption: str = "",
) -> list[Path]:
    """Every stability map of a sweep (layout in the module docstring); [] if none fits.

    ``rows`` are typed sweep rows: grid keys with their values, ``stable`` (bool) and
    ``tracking_rmse_m`` (m).
    """
    layout = map_layout(axes)
    if layout is None:
        return []
    constants = [a for a in axes if len(a.values) == 1]
    const = ", ".join(f"{a.key}={format_value(a.values[0])}" for a in constants)
    base = f"{scenario}: stability" + (f" ({const})" if const else "")
    paths: list[Path] = []
    if not layout.split:
        paths.append(
            plot_stability_map(
                rows, layout.x, layout.y, out_dir / "stability.png", base, caption=caption
            )
        )
    combos = itertools.product(*(a.values for a in layout.split)) if layout.split else ()
    for combo in combos:
        fixed = {a.key: v for a, v in zip(layout.split, combo, strict=True)}
        name = "_".join(_file_part(v) for v in combo)
        where = ", ".join(f"{k}={format_value(v)}" for k, v in fixed.items())
        paths.append(
            plot_stability_map(
                rows,
                layout.x,
                layout.y,
                out_dir / f"stability_{name}.png",
                f"{base}, {where}",
                fixed,
                caption,
            )
        )
    if layout.overview_y is not None:
        paths.append(
            plot_stability_map(
                rows, layout.x, layout.overview_y, out_dir / "stability.png", base, caption=caption
            )
        )
    return paths
