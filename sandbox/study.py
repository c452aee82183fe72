"""The mechanism study of docs/paper-behaviour.md: how the paper's behaviours depend on the choices
it leaves open.

Each sweep point flies one scenario on the PyBullet plant with the default NMPC, changed by
parameter overrides (`load_scenario(name, overrides)`, the CLI's `--set`), NMPC settings, and a
scale of every POI's K_dec; it records the measures of sandbox/claims.py:

- conglomerate: P2's first visit (the escape), P2's heat when the drone leaves the basin, the
  basin rounds before it, and which of the conglomerate's paper claims hold;
- obstacle: the full-coverage time with the box and without it (the same POIs), their ratio.

    python -m sandbox.study run [--sweep NAME ...] [--data docs/data/study.json]   # fly (slow)
                                [--jobs N | --scheduler tcp://host:port]       # on Dask
    python -m sandbox.study figures [--data ...] [--out docs/img]                  # redraw

`run` appends each point to the data file as soon as it is flown and skips points already
there, so an interrupted sweep resumes. Each figure function takes the loaded results and
returns the Figure.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sandbox import claims as C

DATA = Path(__file__).resolve().parent.parent / "docs" / "data" / "study.json"
IMG = Path(__file__).resolve().parent.parent / "docs" / "img"


@dataclass(frozen=True)
class Point:
    """One sweep point: what differs from the default NMPC on the scenario."""

    sweep: str
    scenario: str  # "conglomerate" or "obstacle"
    label: str
    params: dict[str, Any] = field(default_factory=dict)  # load_scenario overrides ('section.field')
    nmpc: dict[str, Any] = field(default_factory=dict)  # NMPCSettings fields
    k_dec_scale: float = 1.0  # every POI's K_dec times this
    duration_s: float = 130.0

    @property
    def key(self) -> str:
        return json.dumps([self.scenario, self.params, self.nmpc, self.k_dec_scale, self.duration_s], sort_keys=True)


def scenario_for(point: Point, free: bool = False):
    """The scenario of a point (without its obstacles when `free`)."""
    from sandbox.scenario import load_scenario

    sc = load_scenario(point.scenario, point.params)
    if point.k_dec_scale != 1.0:
        sc = dataclasses.replace(
            sc, pois=tuple(dataclasses.replace(p, k_dec=p.k_dec * point.k_dec_scale) for p in sc.pois)
        )
    return C.free_space_scenario(sc) if free else sc


def fly(point: Point, free: bool = False):
    """Fly a point with the NMPC (the scenario's [controller.nmpc] table, updated by point.nmpc)."""
    from sandbox.control.registry import make_controller, scenario_settings
    from sandbox.loop import run

    sc = scenario_for(point, free)
    ctrl = make_controller("nmpc", {**scenario_settings(sc.controller, "nmpc"), **point.nmpc})
    return run(sc, ctrl, point.duration_s)


_FREE: dict[str, Any] = {}


def measure(point: Point) -> dict[str, Any]:
    """Fly the point (twice for the obstacle: with and without the box) and return its measures."""
    t0 = time.perf_counter()
    run = fly(point)
    out: dict[str, Any] = {
        "sweep": point.sweep,
        "scenario": point.scenario,
        "label": point.label,
        "params": point.params,
        "nmpc": point.nmpc,
        "k_dec_scale": point.k_dec_scale,
        "duration_s": point.duration_s,
        "contact_steps": int(run.contact.sum()),
        "fallbacks": int(run.fallback.sum()),
    }
    free = None
    if point.scenario == "conglomerate":
        e = C.escape(run)
        out.update(
            escape_s=e.far_first_s,
            departure_s=e.departure_s,
            p2_heat_departure=e.heat_departure,
            p2_heat_arrival=e.heat_arrival,
            rounds=e.rounds,
            p2_peak_heat=float(run.heat[:, 1].max()),
        )
    elif point.scenario == "obstacle":
        free_key = json.dumps(
            [
                {k: v for k, v in point.params.items() if not k.startswith("sensors.")},
                point.nmpc,
                point.k_dec_scale,
                point.duration_s,
            ],
            sort_keys=True,
        )
        if free_key not in _FREE:  # without the box the rays see nothing: one free run per heat law
            _FREE[free_key] = fly(point, free=True)
        free = _FREE[free_key]
        out.update(coverage_s=C.coverage_s(run), coverage_free_s=C.coverage_s(free))
        out["ratio"] = out["coverage_s"] / out["coverage_free_s"]
    rows = C.check_run(run, free_run=free)
    out["claims"] = {r.claim: r.holds for r in rows if r.table == "paper"}
    out["measured"] = {r.claim: r.measured for r in rows if r.table != "engineering"}
    if point.sweep == "candidate":  # its figures go beside the default's gallery
        from sandbox.plots import save_figure
        from sandbox.plots.paper import scenario_figures

        for stem, fig in scenario_figures(run).items():
            save_figure(fig, IMG / "candidate" / stem, formats=("png",))
    out["verdict_ok"] = all(r.holds for r in rows if r.table == "engineering")
    out["wall_s"] = time.perf_counter() - t0
    return {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in out.items()}


# -- the sweeps (coarse: each conglomerate point is ~10-50 s of CPU, an obstacle point twice) -------


def _rays(n: int) -> list[float]:
    return [2 * np.pi * k / n for k in range(n)]


#: (rate factor, K_dec scale) of the candidate paper-behaviour region (docs/paper-behaviour.md)
CANDIDATE = (0.0125, 1.0)


def _sweeps() -> dict[str, list[Point]]:
    """Coarse on purpose: a conglomerate point is 130 s of flight (10-70 s of CPU on 2 shared
    cores), an obstacle point two 120 s flights. The default (rate 0.02, sigma_max 2) is in
    cong-options and obst-rate-rays."""
    return {
        "cong-options": [
            Point("cong-options", "conglomerate", "default"),
            Point("cong-options", "conglomerate", "normalised (7)", {"heat.gaussian_normalised": True}),
            Point(
                "cong-options",
                "conglomerate",
                "normalised, K_dec x14",
                {"heat.gaussian_normalised": True},
                k_dec_scale=2 * np.pi * 1.5**2,
            ),
            Point("cong-options", "conglomerate", "K_dec x0.5", k_dec_scale=0.5),
            Point("cong-options", "conglomerate", "K_dec x0.25", k_dec_scale=0.25),
            Point("cong-options", "conglomerate", "horizon 3 s", {"mpc.horizon_s": 3.0, "mpc.steps": 60}),
            Point("cong-options", "conglomerate", "xi slack 1e2", nmpc={"slack_weight_xi": 1e2}),
            Point("cong-options", "conglomerate", "terminal Q_f,xi x100", {"mpc.qf_xi": 1000.0}),
        ],
        # weaker cooling (K_dec x0.25 held the drone 2 rounds in the basin) on a slower heat clock
        "cong-kdec": [
            Point("cong-kdec", "conglomerate", f"rate {r:g}, K_dec x{k:g}", {"heat.rate_factor": r}, k_dec_scale=k)
            for r, k in ((0.0125, 0.25), (0.01, 0.25), (0.02, 0.15), (0.015, 0.25))
        ],
        # the heat clock alone, at full K_dec: c = 0.01 cycled for 130 s, c = 0.02 escapes at 24 s
        "cong-clock": [
            Point("cong-clock", "conglomerate", f"rate {r:g}", {"heat.rate_factor": r}) for r in (0.0125, 0.015)
        ],
        # the candidate region on every scenario (the other claims must hold too)
        "candidate": [
            Point(
                "candidate",
                name,
                f"candidate: rate {CANDIDATE[0]:g}, K_dec x{CANDIDATE[1]:g}",
                {"heat.rate_factor": CANDIDATE[0]},
                k_dec_scale=CANDIDATE[1],
                duration_s=d,
            )
            for name, d in (
                ("conglomerate", 120.0),
                ("distributed", 60.0),
                ("wall", 60.0),
                ("obstacle", 120.0),
                ("arena", 60.0),
            )
        ],
        "obst-rate-rays": [
            Point(
                "obst-rate-rays",
                "obstacle",
                f"rate {r:g}, {n} rays",
                {"heat.rate_factor": r, "sensors.angles_rad": _rays(n)},
                duration_s=120.0,
            )
            for n, r in ((8, 0.02), (4, 0.02), (8, 0.01), (8, 0.05))
        ],
        "cong-rate-sigma": [
            Point(
                "cong-rate-sigma",
                "conglomerate",
                f"rate {r:g}, sigma_max {s:g}",
                {"heat.rate_factor": r, "heat.sigma_max_m": s},
            )
            for r, s in ((0.01, 2.0), (0.05, 2.0), (0.02, 1.0), (0.02, 3.0))
        ],
        "obst-options": [
            Point("obst-options", "obstacle", "sigma_max 3", {"heat.sigma_max_m": 3.0}, duration_s=120.0),
            Point(
                "obst-options",
                "obstacle",
                "normalised, K_dec x14",
                {"heat.gaussian_normalised": True},
                k_dec_scale=2 * np.pi * 1.5**2,
                duration_s=120.0,
            ),
        ],
    }


SWEEPS = _sweeps()


def load(data: Path = DATA) -> list[dict[str, Any]]:
    return json.loads(data.read_text()) if data.exists() else []


def run_sweeps(names, data: Path = DATA, runner=None) -> int:
    """Fly the points of the named sweeps that the data file does not hold yet; returns how many
    FAILED (raised).

    Each point is a case of `runner` (sandbox/sweep.py; default serial): ``--jobs N`` flies N at
    once on a local Dask cluster, ``--scheduler ADDR`` on an existing one, with the same measures
    (the flights are seeded; `wall_s` aside). Each point is appended to the data file as soon as
    it is done (an interrupted study resumes); at the end the file is in the sweeps' order
    whatever order the points finished in. A point that raised is printed as FAILED and left out
    of the file, so the next run tries it again.
    """
    from sandbox.sweep import Case, SerialRunner

    results = load(data)
    done = {
        json.dumps([r["scenario"], r["params"], r["nmpc"], r["k_dec_scale"], r["duration_s"]], sort_keys=True)
        for r in results
    }
    todo: list[tuple[str, Point]] = []
    for name in names:
        for p in SWEEPS[name]:
            if p.key not in done:
                todo.append((name, p))
                done.add(p.key)
    cases = [Case(f"{name}: {p.label} #{i}", measure, (p,)) for i, (name, p) in enumerate(todo)]
    failed = 0

    def on_point(n_done: int, total: int, result) -> None:
        nonlocal failed
        if not result.ok:
            failed += 1
            print(f"[{n_done}/{total}] {result.label}: FAILED ({result.error})", flush=True)
            return
        r = result.value
        results.append(r)
        data.parent.mkdir(parents=True, exist_ok=True)
        data.write_text(json.dumps(results, indent=1))
        shown = ("escape_s", "p2_heat_departure", "rounds", "coverage_s", "coverage_free_s", "ratio", "wall_s")
        print(
            f"[{n_done}/{total}] {result.label}: " + ", ".join(f"{k}={r.get(k)}" for k in shown if k in r),
            flush=True,
        )

    active = SerialRunner() if runner is None else runner
    active.map(cases, on_point)
    order = {p.key: i for i, p in enumerate(pt for n in SWEEPS for pt in SWEEPS[n])}

    def key(r: dict[str, Any]) -> str:
        return json.dumps([r["scenario"], r["params"], r["nmpc"], r["k_dec_scale"], r["duration_s"]], sort_keys=True)

    if cases and results:  # the sweeps' order, old points (of sweeps since renamed) last as they were
        results.sort(key=lambda r: order.get(key(r), len(order)))
        data.write_text(json.dumps(results, indent=1))
    return failed


# -- the maps ------------------------------------------------------------------------------------


def _num(v):
    return np.nan if v is None else float(v)


def fig_escape_map(results):
    """Conglomerate, rate factor x sigma_max: P2's first visit (s) and P2's heat at departure."""
    import matplotlib.pyplot as plt

    rows = [r for r in results if r["sweep"] in ("cong-rate-sigma", "cong-clock") or r["label"] == "default"]

    def rate(r):
        return r["params"].get("heat.rate_factor", 0.02)

    def sig(r):
        return r["params"].get("heat.sigma_max_m", 2.0)

    rates, sigmas = sorted({rate(r) for r in rows}), sorted({sig(r) for r in rows})
    esc = np.full((len(sigmas), len(rates)), np.nan)
    heat = np.full_like(esc, np.nan)
    rounds = np.zeros_like(esc)
    for r in rows:
        i, j = sigmas.index(sig(r)), rates.index(rate(r))
        esc[i, j], heat[i, j], rounds[i, j] = _num(r["escape_s"]), _num(r["p2_heat_departure"]), r["rounds"]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), layout="constrained")
    for ax, z, title, unit, (vmin, vmax) in (
        (axes[0], esc, "P2's first visit (escape)", "s", (0, 130)),
        (axes[1], heat, "P2's heat when leaving the basin", "xi / xi_max", (0, 1)),
    ):
        im = ax.imshow(z, origin="lower", cmap="viridis", vmin=vmin, vmax=vmax, aspect="auto")
        for i in range(len(sigmas)):
            for j in range(len(rates)):
                if not any(sigmas.index(sig(r)) == i and rates.index(rate(r)) == j for r in rows):
                    continue  # not flown
                txt = "never" if not np.isfinite(z[i, j]) else f"{z[i, j]:.3g}"
                ax.text(
                    j,
                    i,
                    f"{txt}\n{int(rounds[i, j])} rd",
                    ha="center",
                    va="center",
                    fontsize=8,
                    color="black" if not np.isfinite(z[i, j]) or z[i, j] >= 0.6 * vmax else "white",
                )
        ax.set(
            xticks=range(len(rates)),
            xticklabels=[f"{r:g}" for r in rates],
            yticks=range(len(sigmas)),
            yticklabels=[f"{s:g}" for s in sigmas],
            xlabel="heat.rate_factor",
            ylabel="heat.sigma_max_m [m]",
            title=title,
        )
        fig.colorbar(im, ax=ax, label=unit)
    fig.suptitle(
        "Conglomerate, 130 s, default NMPC (full K_dec): the paper has 114 s and a heat near 1 "
        "(rd: basin rounds before P2)"
    )
    return fig


def fig_escape_options(results):
    """Conglomerate, one choice changed at a time: escape time and P2's heat at departure."""
    import matplotlib.pyplot as plt

    rows = [r for r in results if r["sweep"] in ("cong-options", "cong-kdec")]
    labels = [r["label"] for r in rows]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), layout="constrained", sharey=True)
    y = np.arange(len(rows))
    esc = [_num(r["escape_s"]) for r in rows]
    axes[0].barh(
        y,
        [130 if not np.isfinite(e) else e for e in esc],
        color=["0.7" if not np.isfinite(e) else "tab:blue" for e in esc],
    )
    axes[0].axvspan(*C.ESCAPE_WINDOW_S, color="tab:green", alpha=0.2, label="paper: ~114 s")
    for yi, e, r in zip(y, esc, rows, strict=True):
        axes[0].text(
            2, yi, ("never" if not np.isfinite(e) else f"{e:.0f} s") + f", {r['rounds']} rd", va="center", fontsize=8
        )
    axes[0].set(yticks=y, yticklabels=labels, xlabel="P2's first visit [s] (grey: not within 130 s)", xlim=(0, 135))
    axes[0].legend(fontsize=8)
    axes[1].barh(y, [_num(r["p2_heat_departure"]) for r in rows], color="tab:orange")
    axes[1].axvline(C.NEAR_MAX_FRACTION, color="tab:green", ls="--", label=f"{C.NEAR_MAX_FRACTION:g} xi_max")
    axes[1].set(xlabel="P2's heat when leaving the basin", xlim=(0, 1.02))
    axes[1].legend(fontsize=8)
    fig.suptitle("Conglomerate: one choice the paper leaves open changed at a time (rd: basin rounds before P2)")
    return fig


def fig_cooling_clock_map(results):
    """Conglomerate, K_dec scale x rate factor (the cooling strength against the heat clock):
    where the escape lands, and whether it is the paper's (2 rounds, P2 >= 0.8 xi_max, 100-130 s)."""
    import matplotlib.pyplot as plt

    rows = [
        r
        for r in results
        if r["scenario"] == "conglomerate"
        and not r["nmpc"]
        and r["duration_s"] == 130.0
        and set(r["params"]) <= {"heat.rate_factor"}
    ]
    fig, ax = plt.subplots(figsize=(7.5, 4.6), layout="constrained")
    lo, hi = C.ESCAPE_WINDOW_S
    for n, r in enumerate(sorted(rows, key=lambda r: (r["params"].get("heat.rate_factor", 0.02), r["k_dec_scale"]))):
        rate, k = r["params"].get("heat.rate_factor", 0.02), r["k_dec_scale"]
        esc, h = _num(r["escape_s"]), _num(r["p2_heat_departure"])
        paper = r["rounds"] >= C.BASIN_ROUNDS and h >= C.NEAR_MAX_FRACTION and lo <= esc <= hi
        sc = ax.scatter(
            rate,
            k,
            c=[130 if not np.isfinite(esc) else esc],
            cmap="viridis",
            vmin=0,
            vmax=130,
            s=260,
            marker="*" if paper else "o",
            edgecolors="red" if paper else "k",
        )
        ax.annotate(
            ("never" if not np.isfinite(esc) else f"{esc:.0f} s") + f"\n{r['rounds']} rd, {h:.2f}",
            (rate, k),
            textcoords="offset points",
            xytext=(0, 12 if n % 2 else -30),
            fontsize=7,
            ha="center",
        )
    ax.set(
        xlabel="heat.rate_factor (the heat clock)",
        ylabel="K_dec scale (flown, unnormalised well)",
        xlim=(0.007, 0.024),
        ylim=(0.0, 1.15),
        title="Conglomerate: P2's first visit, basin rounds, P2's heat at departure\n"
        "(star: the paper's escape; grey-yellow: not within 130 s)",
    )
    fig.colorbar(sc, ax=ax, label="P2's first visit [s]")
    return fig


def fig_obstacle_ratio(results):
    """Obstacle: full-coverage time with the box over the time without it, per setting."""
    import matplotlib.pyplot as plt

    rows = [r for r in results if r["scenario"] == "obstacle"]
    fig, ax = plt.subplots(figsize=(8, 4), layout="constrained")
    y = np.arange(len(rows))
    ratio = [_num(r["ratio"]) for r in rows]
    ax.barh(
        y,
        [0 if not np.isfinite(v) else v for v in ratio],
        color=["firebrick" if r["contact_steps"] else "tab:blue" for r in rows],
    )
    for yi, r in zip(y, rows, strict=True):
        ax.text(
            0.03,
            float(yi),
            f"{_num(r['coverage_s']):.0f} s / {_num(r['coverage_free_s']):.0f} s"
            + (f", contact {r['contact_steps']} steps" if r["contact_steps"] else ""),
            va="center",
            fontsize=8,
            color="white",
        )
    ax.axvline(2.0, color="tab:green", ls="--", label="paper: ~90 s / ~45 s")
    ax.axvline(C.SLOWDOWN_MIN, color="tab:green", ls=":", label=f"check: >= {C.SLOWDOWN_MIN:g}")
    ax.set(
        yticks=y,
        yticklabels=[r["label"] for r in rows],
        xlabel="coverage time ratio, box / no box",
        title="Obstacle: how much slower the box makes the first full coverage (red: contact)",
    )
    ax.legend(fontsize=8)
    return fig


FIGURES = {
    "study-escape-map": fig_escape_map,
    "study-escape-options": fig_escape_options,
    "study-cooling-clock": fig_cooling_clock_map,
    "study-obstacle-ratio": fig_obstacle_ratio,
}


def candidate_tables(out_md: Path = DATA.parent / "candidate-claims.md") -> str:
    """Fly the five scenarios (and the obstacle's POIs without the box) at CANDIDATE, each for its
    own duration; write the claims tables and the paper's figures (docs/img/candidate/)."""
    from sandbox.plots import save_figure
    from sandbox.plots.paper import scenario_figures
    from sandbox.scenario import load_scenario

    rows = []
    for name in ("conglomerate", "distributed", "wall", "obstacle", "arena"):
        p = Point(
            "candidate",
            name,
            "candidate",
            {"heat.rate_factor": CANDIDATE[0]},
            k_dec_scale=CANDIDATE[1],
            duration_s=load_scenario(name).duration_s,
        )
        run = fly(p)
        free = fly(p, free=True) if name == "obstacle" else None
        rows += C.check_run(run, free_run=free) + (C.check_run(free) if free is not None else [])
        for stem, fig in scenario_figures(run).items():
            save_figure(fig, IMG / "candidate" / stem, formats=("png",))
    md = C.claims_markdown(rows)
    out_md.write_text(
        f"Candidate: heat.rate_factor = {CANDIDATE[0]:g}, every POI's K_dec x{CANDIDATE[1]:g} "
        "(python -m sandbox.study candidate)\n\n" + md
    )
    return md


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sandbox.study", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="cmd", required=True)
    p_run = sub.add_parser("run", help="fly the sweeps (appends to the data file, resumes)")
    p_run.add_argument("--sweep", action="append", choices=sorted(SWEEPS), help="default: all")
    p_run.add_argument("--data", type=Path, default=DATA)
    p_run.add_argument("--jobs", type=int, default=1, help="points at once on a local Dask cluster (default 1: serial)")
    p_run.add_argument("--scheduler", metavar="ADDR", help="an existing Dask scheduler, e.g. tcp://host:8786")
    p_fig = sub.add_parser("figures", help="redraw the study's figures from the data file")
    p_fig.add_argument("--data", type=Path, default=DATA)
    p_fig.add_argument("--out", type=Path, default=IMG)
    sub.add_parser("candidate", help="the claims tables and figures at CANDIDATE (docs/data/candidate-claims.md)")
    args = parser.parse_args(argv)
    if args.cmd == "candidate":
        print(candidate_tables())
        return 0
    if args.cmd == "run":
        from sandbox.sweep import make_runner

        with make_runner(args.jobs, args.scheduler) as runner:
            failed = run_sweeps(args.sweep or list(SWEEPS), args.data, runner)
        return 1 if failed else 0
    from sandbox.plots import save_figure

    results = load(args.data)
    args.out.mkdir(parents=True, exist_ok=True)
    for stem, make in FIGURES.items():
        save_figure(make(results), args.out / stem, formats=("png",))
        print(args.out / f"{stem}.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
