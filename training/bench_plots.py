"""The bench's figures, as PNGs beside ``summary.md`` (`training.bench`).

    curves-PROBLEM.png   misclassification against runs and against the total cost under both cost
                         models, mean and spread over the seeds per sampler (Figs. 8-13, and the
                         cost axis they lack); the loop's classifier at each refit, or the sampler's
                         regression where it has one, whichever is lower at that refit
    noise-PROBLEM.png    each run's tolerance eps / sigma0 against the run index (Fig. 7)
    critic-PROBLEM.png   the critic's error |rbar - r| before each run against the run index (Fig. 14)
    sigma0-PROBLEM.png   greedy's final misclassification against sigma0 (Fig. 6), when the bench
                         ran more than one sigma0
    region-PROBLEM.png   a 2-D problem's true region beside each sampler's learned one (seed 0),
                         the runs drawn on it (Figs. 2-5)

``write_all`` returns the summary.md section that lists them.
"""

from __future__ import annotations

import warnings

from pathlib import Path

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _by(cells, problem):
    out = {}
    for c in cells:
        if c["problem"] == problem:
            out.setdefault((c["sampler"], c["noise"]), []).append(c)
    return out


def _mean_band(xs_list, ys_list, grid):
    ys = np.array([np.interp(grid, xs, ys, left=np.nan, right=ys[-1]) for xs, ys in zip(xs_list, ys_list)])
    with warnings.catch_warnings():  # a grid point before every seed's first run is NaN: a gap in the band
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmean(ys, axis=0), np.nanstd(ys, axis=0)


def curves(out: Path, cells, problem) -> str | None:
    plt = _plt()
    groups = _by(cells, problem)
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.8))
    drawn = False
    for (smp, noise), cs in sorted(groups.items()):
        if smp == "gp_reference":
            m = np.mean([c["misclassification"] for c in cs])
            for ax in axes:
                ax.axhline(100 * m, ls="--", color="k", lw=1, label=f"gp_reference @ {cs[0]['runs']} runs")
            continue
        cs = [c for c in cs if c["curve"]]
        if not cs:
            continue
        drawn = True
        best = [np.array([min(v for v in r[3:] if v is not None) for r in c["curve"]]) for c in cs]
        for ax, col in zip(axes, (0, 1, 2)):
            xs = [np.array([r[col] for r in c["curve"]], float) for c in cs]
            grid = np.linspace(min(x[0] for x in xs), max(x[-1] for x in xs), 60)
            m, sd = _mean_band(xs, best, grid)
            line, = ax.plot(grid, 100 * m, label=f"{smp} (sigma0 {noise:g}, {len(cs)} seeds)")
            ax.fill_between(grid, 100 * (m - sd), 100 * (m + sd), color=line.get_color(), alpha=0.15)
    if not drawn:
        plt.close(fig)
        return None
    for ax, xl in zip(axes, ("simulation runs", "total cost, monte_carlo (runs at sigma0)", "total cost, iterative (runs at sigma0)")):
        ax.set_xlabel(xl)
        ax.set_ylabel("misclassification (% of the test set)")
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
    axes[1].set_xscale("log")
    axes[0].legend(fontsize=7)
    budget = max(c["budget"] for c in cells if c["problem"] == problem)
    fig.suptitle(f"{problem}: misclassification vs runs and vs cost (budget {budget} runs; mean ± sd over seeds)")
    name = f"curves-{problem}.png"
    fig.tight_layout()
    fig.savefig(out / name, dpi=90)
    plt.close(fig)
    return name


def per_run(out: Path, cells, problem, key: str, ylabel: str, title: str, stem: str) -> str | None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4.8))
    drawn = False
    for (smp, noise), cs in sorted(_by(cells, problem).items()):
        rows = [np.array([np.nan if v is None else v for v in c[key]], float) for c in cs if c.get(key)]
        if not rows or np.all(np.isnan(np.concatenate(rows))):
            continue
        n = min(len(r) for r in rows)
        stack = np.stack([r[:n] for r in rows])
        seen = np.isfinite(stack).sum(axis=0)  # a run index no seed has a value for stays NaN (a gap in the line)
        y = np.where(seen > 0, np.nansum(stack, axis=0) / np.maximum(seen, 1), np.nan)
        if key == "eps":
            y = y / noise
        ax.plot(np.arange(1, n + 1), y, lw=1, label=f"{smp} (sigma0 {noise:g}, {len(rows)} seeds)")
        drawn = True
    if not drawn:
        plt.close(fig)
        return None
    ax.set_xlabel("run index")
    ax.set_ylabel(ylabel)
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title(f"{problem}: {title} (mean over seeds)")
    name = f"{stem}-{problem}.png"
    fig.tight_layout()
    fig.savefig(out / name, dpi=90)
    plt.close(fig)
    return name


def sigma0(out: Path, cells, problem) -> str | None:
    cs = [c for c in cells if c["problem"] == problem and c["sampler"] == "greedy"]
    noises = sorted({c["noise"] for c in cs})
    if len(noises) < 2:
        return None
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 4.5))
    m = [100 * np.mean([c["misclassification"] for c in cs if c["noise"] == s]) for s in noises]
    sd = [100 * np.std([c["misclassification"] for c in cs if c["noise"] == s]) for s in noises]
    ax.errorbar(noises, m, yerr=sd, marker="o", capsize=3, label="greedy")
    ax.set_xlabel("sigma0 (relative QoI noise of a run)")
    ax.set_ylabel("misclassification (% of the test set)")
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title(f"{problem}: greedy vs sigma0 ({cs[0]['budget']} runs)")
    name = f"sigma0-{problem}.png"
    fig.tight_layout()
    fig.savefig(out / name, dpi=90)
    plt.close(fig)
    return name


def region(out: Path, cells, problem) -> str | None:
    from mavguard.model import load_model

    from .problems import get_problem

    files = sorted((out / "models").glob(f"{problem}-*-0-*.mgm")) if (out / "models").exists() else []
    if not files:
        return None
    p = get_problem(problem)
    if p.dim != 2:
        return None
    plt = _plt()
    g = np.linspace(-1, 1, 160)
    gx, gy = np.meshgrid(g, g)
    xu = np.stack([gx.ravel(), gy.ravel()], axis=1)
    a = p.box.from_unit(xu)
    truth = p.true_valid(a).reshape(gx.shape)
    panels = len(files) + 1
    cols = min(panels, 4)
    rows = (panels + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 3.8 * rows), squeeze=False)
    ext = (p.box.lo[0], p.box.hi[0], p.box.lo[1], p.box.hi[1])
    axes[0][0].imshow(truth, origin="lower", extent=ext, cmap="Greens", vmin=0, vmax=1.4, aspect="auto")
    axes[0][0].set_title(f"{problem}: true valid region")
    for k, f in enumerate(files, start=1):
        ax = axes[k // cols][k % cols]
        m = load_model(f)
        learned = m.predict_valid(a).reshape(gx.shape)
        ax.imshow(learned, origin="lower", extent=ext, cmap="Blues", vmin=0, vmax=1.4, aspect="auto")
        ax.contour(p.box.from_unit(xu)[:, 0].reshape(gx.shape), p.box.from_unit(xu)[:, 1].reshape(gx.shape),
                   truth.astype(float), levels=[0.5], colors="g", linewidths=1)
        cell = next((c for c in cells if c["problem"] == problem and c["sampler"] == m.meta.get("sampler") and c["seed"] == 0), None)
        if cell is not None:
            ax.set_title(f"{cell['sampler']}: learned, {cell['runs']} runs, {100 * cell['misclassification']:.2f} %", fontsize=9)
            if cell.get("x"):
                x = np.asarray(cell["x"], float)
                ax.scatter(x[:, 0], x[:, 1], s=5, c="r", label="runs")
    for k, f in enumerate(files, start=1):
        ax = axes[k // cols][k % cols]
        ax.set_xlabel(p.box.names[0])
        ax.set_ylabel(p.box.names[1])
    for k in range(panels, rows * cols):
        axes[k // cols][k % cols].axis("off")
    axes[0][0].set_xlabel(p.box.names[0])
    axes[0][0].set_ylabel(p.box.names[1])
    fig.suptitle(f"{problem}: true region (green) and each sampler's learned valid region (blue), seed 0; green line: true boundary; red: the runs")
    fig.tight_layout()
    name = f"region-{problem}.png"
    fig.savefig(out / name, dpi=80)
    plt.close(fig)
    return name


def write_all(out: Path, cells) -> str:
    """Every figure the cells allow; the summary.md section naming them."""
    names = []
    for problem in sorted({c["problem"] for c in cells}):
        names += [curves(out, cells, problem),
                  per_run(out, cells, problem, "eps", "tolerance eps / sigma0", "each run's noise level", "noise"),
                  per_run(out, cells, problem, "critic_err", "|rbar - r| before the run", "the critic's error", "critic"),
                  sigma0(out, cells, problem), region(out, cells, problem)]
    names = [n for n in names if n]
    return "\n## Figures\n\n" + "\n".join(f"- [{n}]({n})" for n in names) + "\n"
