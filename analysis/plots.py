"""Figures of the analysis report (matplotlib, Agg backend, PNG files).

Each function draws one figure from the tables of :mod:`analysis.tables` and
writes it to ``path`` (PNG, 100 dpi by default); nothing is shown on screen.
The figures use a matplotlib ``Figure`` object directly (not ``pyplot``), so
no global state is touched and no display is needed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from analysis.tables import RESPONSES, Levels, ModelSet

#: Colours of the two display methods (Combined is the magenta overlay).
#: Markers of the task levels in table order (the thesis: a filled square for two tones, an open diamond
#: for one); the first is filled, the others open.
_TASK_MARKERS = ("s", "D", "^", "v", "o", "P")


def _figure(width_in: float, height_in: float):
    from matplotlib.figure import Figure
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    fig = Figure(figsize=(width_in, height_in))
    FigureCanvasAgg(fig)
    return fig


def _save(fig, path: Path, dpi: int) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, format="png", dpi=dpi)
    return path


def _panels(n: int):
    """A figure of ``n`` panels (at least one), three to a row: ``(figure, generator of axes)``."""
    n = max(1, n)
    cols = min(3, n)
    rows = int(np.ceil(n / cols))
    fig = _figure(4.0 * cols, 3.2 * rows)
    return fig, (fig.add_subplot(rows, cols, i + 1) for i in range(n))


def _finish_panel(ax, ticks: list[str], title: str, *, legend: bool) -> None:
    """An LS-means panel's axes: one x tick per level, the title, the y label and grid, the legend once."""
    ax.set_xticks(range(len(ticks)), ticks)
    ax.set_xlim(-0.5, len(ticks) - 0.3)
    ax.set_title(title, fontsize=10)
    ax.set_ylabel("LS mean (+-1 SE)")
    ax.grid(axis="y", alpha=0.3)
    if legend:
        ax.legend(fontsize=7, loc="best")


def plot_lsmeans(models: ModelSet, path: str | Path, *, dpi: int = 100) -> Path:
    """LS means with +-1 SE error bars, one panel per modelled response.

    In each panel the x axis is the display method; the large markers are the
    display LS means (Tables 2.1, 2.2, 3.3), the small ones beside them the
    display x task LS means (Table 3.2), with open markers for the one-tone task.
    The panel title carries the display effect's p value. Levels, labels and colours are the
    protocol's (``models.levels``).
    """
    from analysis.tables import p_text

    lv = models.levels or Levels.default()
    order = lv.display_order
    responses = [r for r in RESPONSES if r in models]
    fig, panels = _panels(len(responses))
    for i, (resp, ax) in enumerate(zip(responses, panels)):
        m = models[resp]
        d = m.lsmeans["display"].set_index("display")
        dt = m.lsmeans["display:task"].set_index(["display", "task"])
        for j, disp in enumerate(order):
            if disp not in d.index:
                continue
            colour = lv.display_colours[disp]
            ax.errorbar([j], [d.loc[disp, "lsmean"]], yerr=[d.loc[disp, "se"]], fmt="o", ms=9, capsize=5,
                        color=colour, label="display LS mean" if j == 0 else None)
            for k, task in enumerate(lv.task_order):
                if (disp, task) not in dt.index:
                    continue
                ax.errorbar([j + 0.22 + 0.1 * k], [dt.loc[(disp, task), "lsmean"]], yerr=[dt.loc[(disp, task), "se"]],
                            fmt=_TASK_MARKERS[k % len(_TASK_MARKERS)], ms=5, capsize=3, color=colour,
                            mfc=colour if k == 0 else "white",
                            label=f"{lv.task_labels[task]}" if j == 0 else None)
        _finish_panel(ax, [lv.display_labels[x] for x in order],
                      f"{RESPONSES[resp]}\n(display {p_text(m.p('display'))})", legend=i == 0)
    if not responses:
        fig.add_subplot(1, 1, 1).text(0.5, 0.5, "no response could be modelled", ha="center", va="center")
    return _save(fig, path, dpi)


def plot_factor_lsmeans(models: ModelSet, factor: str, path: str | Path, *, dpi: int = 100) -> Path:
    """LS means (+-1 SE) of each modelled response by the levels of the extra factor ``factor``.

    In each panel the x axis is the factor's levels (the protocol's order and labels); the large
    markers are the factor's LS means, the small ones beside them the display x factor LS means in
    the display levels' colours. The panel title carries the factor's p value.
    """
    from analysis.tables import p_text

    lv = models.levels or Levels.default()
    order, labels = lv.order_of(factor), lv.labels_of(factor)
    colours = {x.key: x.colour for f in lv.factors if f.key == factor for x in f.levels}
    responses = [r for r in RESPONSES if r in models and factor in models[r].lsmeans]
    fig, panels = _panels(len(responses))
    for i, (resp, ax) in enumerate(zip(responses, panels)):
        m = models[resp]
        e = m.lsmeans[factor].set_index(factor)
        cross = m.lsmeans.get(f"display:{factor}")
        cross = cross.set_index(["display", factor]) if cross is not None else None
        for j, level in enumerate(order):
            if level not in e.index:
                continue
            ax.errorbar([j], [e.loc[level, "lsmean"]], yerr=[e.loc[level, "se"]], fmt="o", ms=9, capsize=5,
                        color=colours[level], label=f"{factor} LS mean" if j == 0 else None)
            for k, disp in enumerate(lv.display_order):
                if cross is None or (disp, level) not in cross.index:
                    continue
                ax.errorbar([j + 0.22 + 0.1 * k], [cross.loc[(disp, level), "lsmean"]],
                            yerr=[cross.loc[(disp, level), "se"]], fmt="s", ms=5, capsize=3,
                            color=lv.display_colours[disp], label=lv.display_labels[disp] if j == 0 else None)
        _finish_panel(ax, [labels[x] for x in order], f"{RESPONSES[resp]}\n({factor} {p_text(m.p(factor))})",
                      legend=i == 0)
    if not responses:
        fig.add_subplot(1, 1, 1).text(0.5, 0.5, f"no response has a model with {factor}", ha="center", va="center")
    return _save(fig, path, dpi)


def plot_detection_per_video(per_video: pd.DataFrame, path: str | Path, *, video_p: float | None = None,
                             dpi: int = 100, levels: Levels | None = None) -> Path:
    """Observed detection rate (%) per study video, one bar per display method.

    ``per_video`` is :func:`analysis.tables.detection_per_video`'s table.
    """
    from analysis.tables import p_text

    lv = levels or Levels.default()
    fig = _figure(max(5.0, 0.8 * len(per_video) + 2), 3.6)
    ax = fig.add_subplot(1, 1, 1)
    x = np.arange(len(per_video))
    n = len(lv.display_order)
    width = 0.76 / n
    for k, disp in enumerate(lv.display_order):
        ax.bar(x + (k - (n - 1) / 2) * width, 100 * per_video[f"rate_{disp}"].to_numpy(dtype=float), width,
               color=lv.display_colours[disp], label=lv.display_labels[disp])
    ax.plot(x, 100 * per_video["rate"].to_numpy(dtype=float), "k_", ms=18, mew=2, label="both" if n == 2 else "all")
    ax.set_xticks(x, [f"{v}\n(#{n})" for v, n in zip(per_video["video"], per_video["number"])])
    ax.set_ylim(0, 119)
    ax.set_yticks(range(0, 101, 20))
    ax.set_ylabel("targets detected (%)")
    title = "Detection rate per video"
    if video_p is not None:
        title += f" (video effect {p_text(video_p)})"
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8, loc="upper center", ncol=3, frameon=False)
    ax.grid(axis="y", alpha=0.3)
    return _save(fig, path, dpi)


def plot_detection_per_target(per_target: pd.DataFrame, path: str | Path, *, dpi: int = 100,
                              levels: Levels | None = None) -> Path:
    """Detection rate (%) of each target by display method, regularly missed targets in red.

    ``per_target`` is :func:`analysis.tables.detection_per_target`'s table.
    """
    lv = levels or Levels.default()
    n = len(per_target)
    fig = _figure(7.0, max(2.5, 0.32 * n + 1.2))
    ax = fig.add_subplot(1, 1, 1)
    y = np.arange(n)[::-1]
    k_levels = len(lv.display_order)
    height = 0.8 / k_levels
    for k, disp in enumerate(lv.display_order):
        ax.barh(y + ((k_levels - 1) / 2 - k) * height, 100 * per_target[f"rate_{disp}"].to_numpy(dtype=float),
                height, color=lv.display_colours[disp], label=lv.display_labels[disp])
    labels = [f"{v} {t} ({kind}, {det})" for v, t, kind, det in
              zip(per_target["video"], per_target["target_id"], per_target["kind"], per_target["detectable_in"])]
    ax.set_yticks(y, labels, fontsize=7)
    for tick, missed in zip(ax.get_yticklabels(), per_target["regularly_missed"]):
        if missed:
            tick.set_color("red")
            tick.set_fontweight("bold")
    ax.set_xlim(0, 100)
    ax.set_xlabel("detected (%); red labels: regularly missed")
    ax.set_title("Detection per target", fontsize=10)
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.08 - 0.5 / max(n, 1)), ncol=k_levels,
              frameon=False)
    ax.grid(axis="x", alpha=0.3)
    return _save(fig, path, dpi)


def plot_followup(tables: list, path: str | Path, *, dpi: int = 100) -> Path:
    """Follow-up answers (Tables 3.4-3.6 and question 1) as horizontal percentage bars.

    ``tables`` is :func:`analysis.tables.followup_tables`'s list.
    """
    n = max(1, len(tables))
    fig = _figure(9.0, 2.2 * n)
    for i, t in enumerate(tables):
        ax = fig.add_subplot(n, 1, i + 1)
        v = t.values
        y = np.arange(len(v))[::-1]
        ax.barh(y, v["Percent"].to_numpy(dtype=float), color="#777777")
        ax.set_yticks(y, v["Response"].tolist(), fontsize=7)
        ax.set_xlim(0, 112)
        ax.set_xticks(range(0, 101, 20))
        ax.set_title(t.title, fontsize=8)
        for yy, p in zip(y, v["Percent"].to_numpy(dtype=float)):
            if p == p:
                ax.text(p + 1, yy, f"{p:.1f}%", va="center", fontsize=7)
    ax.set_xlabel("participants (%)")
    return _save(fig, path, dpi)
