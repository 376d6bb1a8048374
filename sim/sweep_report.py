"""What a campaign leaves for a person: error distributions, sensitivities, the worst runs.

Groups are the flights, split by the campaign's ``group_by`` quantities (e.g. with and without ki).
Per group, per metric and per varied quantity:

- **rho**, Spearman's rank correlation of the metric with the quantity (-1..1): how monotonically
  the metric follows it. A V-shaped dependence (a signed error whose sign does not matter) reads
  near 0 here and shows in the scatter plots.
- **effect**, a least-squares line's slope times the quantity's range in the campaign: how much the
  quantity moves the metric over its range, in the metric's units. In a one-at-a-time design the
  line is fitted to the runs that drew this quantity alone (the others at their baseline), and
  **at_max**, the line's value at the top of the range, is what the metric is with that much of the
  quantity alone. In a random design every quantity is drawn in every run and the slope comes from
  one fit on all of them together (the others held fixed, a linear model: R^2 says how well it fits).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from .campaign import Campaign  # noqa: E402

UNITS = {"pos_rmse_m": ("mm", 1e3), "pos_max_m": ("mm", 1e3), "att_rmse_deg": ("deg", 1.0),
         "saturation_fraction": ("%", 100.0), "clock_skew_p50_us": ("us", 1.0), "clock_skew_p99_us": ("us", 1.0),
         "clock_host_offset_p99_us": ("us", 1.0)}  # fmt: skip


def _unit(metric: str) -> tuple[str, float]:
    return UNITS.get(metric, ("", 1.0))


def quantities(campaign: Campaign) -> list[str]:
    """The varied quantities sensitivities are about (not the seed, not the grouping ones)."""
    return list(campaign.swept())


def group_labels(table: pd.DataFrame, campaign: Campaign) -> pd.Series:
    labels = table["flight"].astype(str)
    for g in campaign.group_by:
        labels = labels + ", " + g + "=" + table[g].map(lambda v: f"{v:g}")
    return labels


def _group_order(table: pd.DataFrame, campaign: Campaign, labels: pd.Series) -> list[str]:
    """Flights in campaign order, then the grouping values in ascending order."""
    flight_rank = {f.label: i for i, f in enumerate(campaign.flights)}
    keys = table[["flight", *campaign.group_by]].assign(_label=labels).drop_duplicates("_label")
    keys = keys.assign(_f=keys["flight"].map(flight_rank)).sort_values(["_f", *campaign.group_by])
    return list(keys["_label"])


def _line(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, float]:
    """Least squares y = c0 + X c; returns (c, R^2), NaN where there are too few points."""
    X = x[:, None] if x.ndim == 1 else x  # reshape(len, -1) cannot infer the width of no points
    if len(y) < X.shape[1] + 3:
        return np.full(X.shape[1] + 1, math.nan), math.nan
    A = np.column_stack([np.ones(len(y)), X])
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    total = float(np.sum((y - y.mean()) ** 2))
    r2 = 1.0 - float(np.sum((y - A @ coef) ** 2)) / total if total > 0 else math.nan
    return coef, r2


def _rho(x: np.ndarray, y: np.ndarray) -> float:
    if len(y) < 3 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return math.nan
    return float(pd.Series(x).rank().corr(pd.Series(y).rank()))


def sensitivity(rows: pd.DataFrame, metric: str, campaign: Campaign) -> dict[str, dict[str, float]]:
    """rho, the effect over the range (and at_max, one-at-a-time) of each quantity, for one group's runs."""
    out: dict[str, dict[str, float]] = {}
    qs = quantities(campaign)
    ok = rows[(rows["status"] == "ok") & np.isfinite(rows[metric].to_numpy(dtype=float))]  # a fit through inf is NaN
    if campaign.design == "random":
        coef, r2 = _line(ok[qs].to_numpy(dtype=float), ok[metric].to_numpy(dtype=float)) if qs else (np.zeros(1), math.nan)
    for k, q in enumerate(qs):
        lo, hi = campaign.vary[q].support()
        if campaign.design == "random":
            x, y = ok[q].to_numpy(dtype=float), ok[metric].to_numpy(dtype=float)
            slope, at_max, fit_r2 = coef[k + 1], math.nan, r2
        else:
            alone = ok[ok["varied"] == q]
            x, y = alone[q].to_numpy(dtype=float), alone[metric].to_numpy(dtype=float)
            c, fit_r2 = _line(x, y)
            slope, at_max = c[1], c[0] + c[1] * hi
        out[q] = {"rho": _rho(x, y), "effect": float(slope * (hi - lo)), "at_max": float(at_max), "r2": float(fit_r2),
                  "runs": int(len(y))}  # fmt: skip
    return out


def analyse(table: pd.DataFrame, campaign: Campaign) -> dict[str, Any]:
    """Per group: how many runs, the metrics' quantiles, the sensitivities; and the worst runs."""
    labels = group_labels(table, campaign)
    groups = []
    for label in _group_order(table, campaign, labels):
        rows = table[labels == label]
        ok = rows[rows["status"] == "ok"]
        g: dict[str, Any] = {"group": label, "runs": int(len(rows)), "ok": int(len(ok)), "metrics": {}}
        for m in campaign.metrics:
            v = ok[m][np.isfinite(ok[m].to_numpy(dtype=float))]
            g["metrics"][m] = {
                "nonfinite": int(len(ok) - len(v)),  # ok runs whose metric is NaN or inf: not in the quantiles
                "p50": float(v.quantile(0.5)) if len(v) else math.nan,
                "p90": float(v.quantile(0.9)) if len(v) else math.nan,
                "max": float(v.max()) if len(v) else math.nan,
                "sensitivity": sensitivity(rows, m, campaign),
            }
        groups.append(g)
    first = campaign.metrics[0]
    ok = table[table["status"] == "ok"]
    worst = ok.sort_values(first, ascending=False, kind="stable", key=_nonfinite_first).head(campaign.worst)
    failed = table[table["status"] != "ok"]
    pick = ["run", "flight", "seed", "varied", *[q for q in campaign.vary if q != "seed"]]
    return {
        "design": campaign.design,
        "groups": groups,
        "ranked_by": first,
        "worst": worst[pick + list(campaign.metrics) + ["replay"]].to_dict("records"),
        "failed": failed[pick + ["status", "error", "replay"]].head(max(campaign.worst, 1)).to_dict("records"),
        "failed_count": int(len(failed)),
    }


def _nonfinite_first(values: pd.Series) -> pd.Series:
    """A sort key (descending) that puts a NaN or inf metric above every number: a run whose metric could not
    be computed, or diverged, is the first a person must look at (sort_values alone puts NaN last, hiding it)."""
    v = values.astype(float)
    return v.where(np.isfinite(v), math.inf)


def _save(fig: plt.Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_distributions(table: pd.DataFrame, campaign: Campaign, folder: Path) -> Path:
    labels = group_labels(table, campaign)
    order = _group_order(table, campaign, labels)
    ok = table["status"] == "ok"
    n = len(campaign.metrics)
    cols = min(n, 2)
    rows = math.ceil(n / cols)
    width = max(4.5, 0.8 * len(order) + 1.5)
    fig, axes = plt.subplots(rows, cols, figsize=(width * cols, 3.6 * rows + 0.5), squeeze=False)
    for ax in axes.ravel()[n:]:
        ax.set_visible(False)
    rng = np.random.default_rng(0)  # the strip's jitter only
    for ax, m in zip(axes.ravel(), campaign.metrics):
        unit, scale = _unit(m)
        finite = np.isfinite(table[m].to_numpy(dtype=float))
        data = [table.loc[ok & finite & (labels == g), m].to_numpy(dtype=float) * scale for g in order]
        ax.boxplot([d if len(d) else [np.nan] for d in data], showfliers=False, widths=0.6)
        for k, d in enumerate(data):
            ax.plot(k + 1 + rng.uniform(-0.18, 0.18, len(d)), d, ".", ms=3, alpha=0.6, color=f"C{k % 10}")
        values = np.concatenate(data) if data else np.zeros(0)
        if len(values) and values.min() > 0 and values.max() / values.min() > 30:
            ax.set_yscale("log")  # errors spanning decades; never with zeros (they would vanish)
        ax.set_xticks(range(1, len(order) + 1), order, rotation=30, ha="right", fontsize=8)
        ax.set_ylabel(f"{m} ({unit})" if unit else m)
        ax.grid(alpha=0.3, axis="y")
    fig.suptitle(f"{campaign.name}: distributions over {int(ok.sum())} runs (box: quartiles, whiskers 1.5 IQR)")
    return _save(fig, folder / "distributions.png")


def _informative(table: pd.DataFrame, campaign: Campaign) -> list[str]:
    """The metrics that moved at all (a metric that is 0 in every run has no sensitivity to show)."""
    ok = table[table["status"] == "ok"]
    finite = {m: ok[m].to_numpy(dtype=float)[np.isfinite(ok[m].to_numpy(dtype=float))] for m in campaign.metrics}
    return [m for m in campaign.metrics if len(finite[m]) and np.ptp(finite[m]) > 0]


def plot_sensitivity(analysis: dict[str, Any], campaign: Campaign, folder: Path, metrics: list[str]) -> Path | None:
    """Per metric: groups x quantities, coloured by the size of the effect (log scale within the panel)."""
    qs = quantities(campaign)
    if not qs or not metrics:
        return None
    groups = analysis["groups"]
    alone = campaign.design == "one-at-a-time"
    what = "alone at the top of its range" if alone else "change over the range"
    fig, axes = plt.subplots(len(metrics), 1, figsize=(1.6 * len(qs) + 3, (0.45 * len(groups) + 1.1) * len(metrics) + 0.8),
                             squeeze=False)  # fmt: skip
    for ax, m in zip(axes[:, 0], metrics):
        unit, scale = _unit(m)
        key = "at_max" if alone else "effect"
        size = np.abs(np.array([[g["metrics"][m]["sensitivity"][q][key] for q in qs] for g in groups], dtype=float))
        top = np.nanmax(size) if np.isfinite(size).any() and np.nanmax(size) > 0 else 1.0
        shade = np.clip(np.log10(np.nan_to_num(size, nan=0.0) / top + 1e-12) / 3 + 1, 0, 1)  # 3 decades below the largest: white
        ax.imshow(shade, cmap="Reds", vmin=0, vmax=1.15, aspect="auto")
        for i, g in enumerate(groups):
            for j, q in enumerate(qs):
                s = g["metrics"][m]["sensitivity"][q]
                value = s[key]
                text = "n/a" if math.isnan(value) else (f"{value * scale:.3g}" if alone else f"{value * scale:+.3g}")
                if not math.isnan(s["rho"]):
                    text += f"\nrho {s['rho']:+.2f}"
                ax.text(j, i, text, ha="center", va="center", fontsize=7.5, color="white" if shade[i, j] > 0.75 else "black")
        ax.set_xticks(range(len(qs)), [f"{q}\n(0 .. {campaign.vary[q].support()[1]:g})" if alone else q for q in qs], fontsize=8)
        ax.set_yticks(range(len(groups)), [g["group"] for g in groups], fontsize=8)
        ax.set_title(f"{m}, {what}" + (f" ({unit})" if unit else ""), fontsize=9)
    fig.suptitle(f"{campaign.name}: what each varied quantity does to each metric", fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.98))
    fig.savefig(folder / "sensitivity.png", dpi=110)
    plt.close(fig)
    return folder / "sensitivity.png"


def plot_scatter(table: pd.DataFrame, campaign: Campaign, folder: Path, metrics: list[str]) -> Path | None:
    qs = quantities(campaign)
    if not qs or not metrics:
        return None
    labels = group_labels(table, campaign)
    order = _group_order(table, campaign, labels)
    ok = table["status"] == "ok"
    rows, cols = len(metrics), len(qs)
    fig, axes = plt.subplots(rows, cols, figsize=(2.6 * cols + 1, 2.2 * rows + 1), squeeze=False, sharex="col", sharey="row")
    for i, m in enumerate(metrics):
        unit, scale = _unit(m)
        for j, q in enumerate(qs):
            ax = axes[i][j]
            for k, g in enumerate(order):
                sel = ok & (labels == g) & np.isfinite(table[m].to_numpy(dtype=float))
                if campaign.design == "one-at-a-time":
                    sel &= table["varied"] == q  # the runs that drew this quantity alone
                x, y = table.loc[sel, q].to_numpy(dtype=float), table.loc[sel, m].to_numpy(dtype=float) * scale
                ax.plot(x, y, ".", ms=4, alpha=0.7, color=f"C{k % 10}", label=g if i == 0 and j == 0 else None)
                c, _ = _line(x, y)
                if campaign.design == "one-at-a-time" and not math.isnan(c[0]):
                    xs = np.array(campaign.vary[q].support())
                    ax.plot(xs, c[0] + c[1] * xs, "-", lw=0.8, color=f"C{k % 10}")
            ax.grid(alpha=0.3)
            if i == rows - 1:
                ax.set_xlabel(q, fontsize=8)
            if j == 0:
                ax.set_ylabel(f"{m} ({unit})" if unit else m, fontsize=8)
            ax.tick_params(labelsize=7)
    fig.legend(loc="upper center", ncol=min(len(order), 6), fontsize=8, bbox_to_anchor=(0.5, 1.0))
    fig.tight_layout(rect=(0, 0, 1, 0.93))
    fig.savefig(folder / "scatter.png", dpi=110)
    plt.close(fig)
    return folder / "scatter.png"


def _fmt(value: float, metric: str) -> str:
    unit, scale = _unit(metric)
    return "n/a" if value is None or math.isnan(value) else f"{value * scale:.3g}"


def worst_text(value: float, metric: str) -> str:
    """A worst run's metric: its value in the metric's unit, or saying that it is not a number."""
    if value is None or not math.isfinite(value):
        return f"{value} (not finite)"
    return f"{_fmt(value, metric)} {_unit(metric)[0]}".rstrip()


def _nonfinite_note(s: dict[str, Any]) -> str:
    return f" (and {s['nonfinite']} not finite)" if s.get("nonfinite") else ""


def _signed(value: float) -> str:
    return "n/a" if math.isnan(value) else f"{value:+.2f}"


def _describe(campaign: Campaign, name: str) -> str:
    d = campaign.vary[name]
    if d.kind == "normal":
        return f"normal(mean {d.args[0]:g}, std {d.args[1]:g})" + (f" clipped to [{d.clip[0]:g}, {d.clip[1]:g}]" if d.clip else "")
    if d.kind == "choice":
        return "one of " + ", ".join(f"{v:g}" for v in d.args)
    return f"{d.kind} [{d.args[0]:g}, {d.args[1]:g}]"


def write_report(table: pd.DataFrame, analysis: dict[str, Any], campaign: Campaign, summary: dict[str, Any], folder: Path,
                 figures: list[Path]) -> Path:  # fmt: skip
    lines = [f"# Campaign {campaign.name}", ""]
    flown = table["run_wall_s"].sum()
    lines.append(f"{summary['runs']} runs from `{campaign.source}`: {summary['executed']} flown now, "
                 f"{summary['cached']} from the cache, {summary['failed']} failed; "
                 f"{summary['wall_s']:.0f} s in all on {summary['workers']} worker(s) this time; "
                 f"the runs themselves took {flown:.0f} s of worker time (each run's own wall time, summed, "
                 "whenever it was flown).")  # fmt: skip
    for worker, why in (summary.get("retired_workers") or {}).items():
        lines += ["", f"Worker {worker} could not be restarted to stop a run past its limit ({why}) and was given no more "
                  "runs; its process may still be running that run."]  # fmt: skip
    lines += ["", f"Design: {campaign.design}" + (" (each run draws one quantity, the others at their baseline)"
              if campaign.design == "one-at-a-time" else " (every quantity drawn in every run)") + ".",
              "", "Flights: " + "; ".join(f"{f.label} ({f.duration_s:g} s)" for f in campaign.flights) + ".",
              f"Base imperfections: {'ideal' if campaign.ideal else 'the simulator defaults'}"
              + (", with " + ", ".join(f"{k} = {v:g}" for k, v in campaign.fixed.items()) if campaign.fixed else "") + ".",
              "", "| varied | drawn from |", "| --- | --- |"]  # fmt: skip
    lines += [f"| {q} | {_describe(campaign, q)} |" for q in campaign.vary]
    if "seed" not in campaign.vary and "seed" not in campaign.fixed:
        lines.append("| seed | the run's index |")
    qs = quantities(campaign)
    alone = campaign.design == "one-at-a-time"
    if qs:
        lines += ["", "Sensitivity columns: " + (
            "the metric with the quantity alone at the top of its range (a line through the runs that drew it "
            "alone), and Spearman's rho of those runs." if alone else
            "the change of the metric over the quantity's range (one linear fit on every quantity), and "
            "Spearman's rho; R^2 of the fit.")]  # fmt: skip
    for m in campaign.metrics:
        unit, _ = _unit(m)
        lines += ["", f"## {m}" + (f" ({unit})" if unit else ""), ""]
        head = "| group | runs | p50 | p90 | max |" + "".join(f" {q} |" for q in qs) + ("" if alone else " R^2 |")
        lines += [head, "|" + " --- |" * (5 + len(qs) + (0 if alone else 1))]
        for g in analysis["groups"]:
            s = g["metrics"][m]
            sens = s["sensitivity"]
            cells = "".join(f" {_fmt(sens[q]['at_max' if alone else 'effect'], m)} ({_signed(sens[q]['rho'])}) |" for q in qs)
            r2 = next(iter(sens.values()))["r2"] if sens else math.nan
            tail = "" if alone else f" {'n/a' if math.isnan(r2) else f'{r2:.2f}'} |"
            lines.append(f"| {g['group']} | {g['ok']}/{g['runs']} | {_fmt(s['p50'], m)} | {_fmt(s['p90'], m)} | "
                         f"{_fmt(s['max'], m)}{_nonfinite_note(s)} |{cells}{tail}")  # fmt: skip
    first = analysis["ranked_by"]
    lines += ["", f"## The worst runs by {first}", ""]
    for w in analysis["worst"]:
        lines += [f"- run {w['run']} ({w['flight']}): {first} {worst_text(w[first], first)}", "",
                  f"  `{w['replay']}`", ""]  # fmt: skip
    if analysis["failed_count"]:
        lines += [f"## Failed runs ({analysis['failed_count']})", ""]
        for f in analysis["failed"]:
            lines += [f"- run {f['run']} ({f['flight']}): {f['status']}: {f['error']}", "", f"  `{f['replay']}`", ""]
    lines += ["## Figures", ""] + [f"![{p.stem}]({p.name})" for p in figures]
    path = folder / "report.md"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def write_outputs(table: pd.DataFrame, campaign: Campaign, summary: dict[str, Any], folder: Path) -> tuple[list[Path], dict[str, Any]]:
    """The plots, report.md and summary.json; returns the files and the analysis."""
    folder.mkdir(parents=True, exist_ok=True)
    analysis = analyse(table, campaign)
    figures = [plot_distributions(table, campaign, folder)]
    moved = _informative(table, campaign)
    figures += [p for p in (plot_sensitivity(analysis, campaign, folder, moved), plot_scatter(table, campaign, folder, moved)) if p]
    report = write_report(table, analysis, campaign, summary, folder, figures)
    summary_path = folder / "summary.json"
    text = json.dumps(_null_nonfinite({**summary, **analysis}), indent=1, default=_json_default, allow_nan=False)
    summary_path.write_text(text + "\n", encoding="utf-8")
    return [*figures, report, summary_path], analysis


def _null_nonfinite(value: Any) -> Any:
    """NaN and inf as null: summary.json is strict JSON (a NaN metric heads the worst runs; jq refuses NaN)."""
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _null_nonfinite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_null_nonfinite(v) for v in value]
    return value


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(type(value).__name__)
