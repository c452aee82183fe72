"""The printed side of `recon bench`: the table, the scaling table and the scaling figure."""

from __future__ import annotations

import math
from typing import Any


def format_scaling(rows: list[dict[str, Any]]) -> str:
    """The scaling table; `QP heats` is how many heats the QP keeps as states (the default's
    qp_heats = "auto": every heat up to 10 POIs, 10 beyond; IPOPT and the full QP: all); `real
    time` says whether the median solve fits the control period (the OCP's step), the builds are
    timed with an empty compile cache and from the cache; closing lines list the configurations
    that do not fit their period and the issue's targets missed (`measure.scaling_misses`)."""
    from sandbox.bench.measure import scaling_misses

    head = f"{'config':<17}{'POIs':>6}{'N':>5}{'nz':>5}{'QP heats':>10}{'median ms':>11}{'p95 ms':>9}{'fail':>6}"
    lines = [head + f"{'build cold s':>14}{'cached s':>10}{'period ms':>11}{'real time':>11}"]
    missed = []
    for r in rows:
        period = r.get("period_ms")
        fits = None if period is None else r["median_ms"] <= period
        if fits is False:
            missed.append(f"{r['config']} at {r['n_pois']} POIs, N = {r['steps']}")
        lines.append(
            f"{r['config']:<17}{r['n_pois']:>6}{r['steps']:>5}{r['nz']:>5}{r.get('qp_heats', r['n_pois']):>10}"
            f"{r['median_ms']:>11.2f}"
            f"{r['p95_ms']:>9.2f}{r['failures']:>6}{_f(r.get('build_cold_s'), '14.2f')}"
            f"{_f(r.get('build_cached_s'), '10.2f')}"
            f"{_f(period, '11.0f')}{'-' if fits is None else 'yes' if fits else 'NO':>11}"
        )
    if missed:
        lines.append("cannot run in real time on this machine (median solve > control period): " + "; ".join(missed))
    targets = scaling_misses(rows)
    if targets:
        lines.append("misses the targets of issue 16: " + "; ".join(targets))
    return "\n".join(lines)


def scaling_figure(rows: list[dict[str, Any]]):
    """Two panels: median latency against POIs (N = 30) and against N (5 POIs), per configuration."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    for label in dict.fromkeys(r["config"] for r in rows):
        a = [r for r in rows if r["config"] == label and r["steps"] == 30]
        b = sorted((r for r in rows if r["config"] == label and r["n_pois"] == 5), key=lambda r: r["steps"])
        axes[0].plot([r["n_pois"] for r in a], [r["median_ms"] for r in a], "o-", label=label)
        axes[1].plot([r["steps"] for r in b], [r["median_ms"] for r in b], "o-", label=label)
    axes[0].set(xlabel="POIs (N = 30)", ylabel="median latency per step [ms]", yscale="log")
    axes[1].set(xlabel="horizon steps N (5 POIs, 1.5 s)", yscale="log")
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend()
    fig.tight_layout()
    return fig


def _f(x, fmt: str) -> str:
    width = int("".join(ch for ch in fmt.split(".")[0] if ch.isdigit()) or 0)
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-".rjust(width)
    return format(x, fmt)


def format_table(result: dict[str, Any]) -> str:
    """The printed table: latency, ratio, agreement, closed loop, build."""
    head = (
        f"{'config':<17}{'median':>8}{'p95':>8}{'max':>8}{'x ipopt':>9}{'fail':>5}{'du0 max':>9}"
        f"{'dJ rel':>9}{'wall s':>8}{'RTF':>6}{'heat':>7}{'dheat':>7}{'fb':>4}{'bounds':>7}{'build s':>8}{'mem MB':>7}"
    )
    lines = [
        (
            f"NMPC bench: {result['n_states']} recorded states in {result['n_segments']} windows "
            f"(latency over warm steps, ms); closed loop {result['closed_loop_s'] or 0:g} s conglomerate; "
            f"reference {result['reference']}"
        ),
        head,
        "-" * len(head),
    ]
    verdicts: list[str] = []  # the closed loops that FAILED their verdict, with why
    for c in result["configs"]:
        if c["error"]:
            lines.append(f"{c['label']:<17}error: {c['error'][:100]}")
            continue
        lat, ag, cl, b = c["latency"], c["agreement"], c["closed_loop"] or {}, c["build"]
        failed = bool(cl) and not cl.get("verdict", {"ok": True})["ok"]
        bounds = "-" if not cl else ("FAILED" if failed else "held" if not cl["bounds_broken"] else "BROKEN")
        if failed:
            verdicts.append(
                f"{c['label']}: closed loop {cl['verdict']['label']}: {'; '.join(cl['verdict']['reasons'][:3])}"
            )
        lines.append(
            f"{c['label']:<17}{_f(lat['median_ms'], '8.2f')}{_f(lat['p95_ms'], '8.2f')}{_f(lat['max_ms'], '8.1f')}"
            f"{_f(c['speedup_vs_ipopt'], '9.1f')}{c['failures']:>5d}{_f(ag['du0_max'], '9.1e')}"
            f"{_f(ag['dcost_rel_max'], '9.1e')}{_f(cl.get('wall_s'), '8.1f')}{_f(cl.get('rtf'), '6.1f')}"
            f"{_f(cl.get('mean_summed_heat'), '7.3f')}"
            f"{_f(cl.get('heat_vs_ipopt', math.nan) * 100 if cl else None, '+6.1f')}"
            f"{'%' if cl else ' '}"
            f"{_f(cl.get('fallbacks'), '4d')}{bounds:>7}{_f(b['build_s'], '8.2f')}{_f(b['rss_increase_mb'], '7.0f')}"
        )
    lines.append("thread CPU time of the same warm steps (moves less with the machine's load than the wall time):")
    for c in result["configs"]:
        lat = c["latency"]
        if not c["error"] and "cpu_median_ms" in lat:
            med, p95 = _f(lat["cpu_median_ms"], "7.2f"), _f(lat["cpu_p95_ms"], "7.2f")
            ratio = _f(c.get("cpu_speedup_vs_ipopt"), "6.1f")
            lines.append(f"  {c['label']:<17}cpu median {med} ms  p95 {p95} ms  x ipopt {ratio}")
    lines += verdicts
    lines.append(
        "du0 max: largest first-input difference to the reference (N, N m); dJ rel: largest relative "
        "cost difference; dheat: closed-loop time-averaged summed heat vs the reference; "
        "fb: fallbacks; bounds: held, BROKEN, or FAILED (the closed loop's verdict, sandbox/verdict.py); "
        "mem: resident memory growth over the build (MB)"
    )
    lines.append(f"process peak RSS {result['peak_rss_mb']:.0f} MB")
    if "hpipm" in result:
        lines.append(f"HPIPM: {result['hpipm']}; stage functions compiled with {result.get('compile_flags', '?')}")
    return "\n".join(lines)
