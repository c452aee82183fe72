"""`recon reproduce`: fly the paper's five scenarios, write the figure gallery and the claims table.

    out/
      <scenario>/            one run folder each (log, figures, the paper's figures)
      fig02..fig04.png/svg   the heat-law figures
      obstacle-free/         the obstacle scenario's POIs flown without the box (the
                             comparison of "~90 s compared to ~45 s in free space")
      claims.md, claims.json three tables: the paper's claims (each quoting its sentence),
                             the engineering checks (bounds, fallbacks, verdict), beyond the paper
      README.md              the gallery: every figure with its claim rows

Each run gets its verdict (sandbox/verdict.py), recorded in its meta.json and printed; a run
that FAILED (a contact, a bound broken, off the map, below the floor, a fallback cascade) makes
every claim of its scenario not hold, the reason added to the measured figure: a paper's claim
is not met by a run that crashed, whatever it measured before the crash.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import sys
from pathlib import Path

from sandbox.claims import TABLES, Claim, check_run, claims_markdown, free_space_scenario
from sandbox.cli.common import (
    EXIT_OK,
    EXIT_RUN_FAILED,
    CLIError,
    Progress,
    check_controller_sets,
    output_folder,
    parse_set,
)

SCENARIOS = ("conglomerate", "distributed", "wall", "obstacle", "arena")


def reproduce(
    out_dir: str | Path,
    controller: str | None = None,
    duration_s: float | None = None,
    scenarios=SCENARIOS,
    overrides: dict | None = None,
    progress_factory=None,
    seed: int = 0,
    force: bool = False,
):
    """Run every scenario, write run folders, figures and the claims; returns (claims, run dirs).

    Every run folder (out/<scenario>, and out/obstacle-free) is claimed before anything flies,
    as `recon run` claims its folder (sandbox.log.claim_run_dir): refused when it already holds
    a run unless `force` (which removes the old log and figures first), and locked against a
    second writer until the last run is written.

    Raises
    ------
    sandbox.log.RunDirError
        When a run folder holds a run and not `force`, or another process is writing into it.
    """
    from sandbox.control.registry import default_controller_name, make_controller, scenario_settings
    from sandbox.log import claim_run_dir, save_run
    from sandbox.loop import run
    from sandbox.plots import save_figure
    from sandbox.plots.paper import HEAT_LAW_FIGURES
    from sandbox.plots.run import run_figures
    from sandbox.scenario import load_scenario
    from sandbox.verdict import attach_verdict

    out = Path(out_dir)
    loaded = [(name, load_scenario(name, overrides or {})) for name in scenarios]

    def build(scenario):
        ctrl_name = controller or default_controller_name(scenario.controller)  # behind the safety layer
        return make_controller(ctrl_name, scenario_settings(scenario.controller, ctrl_name))

    for _, scenario in loaded:  # a bad controller name or setting is refused before anything is written
        build(scenario)
    out.mkdir(parents=True, exist_ok=True)
    # the obstacle scenario's claim compares with the same POIs in free space
    labels = [label for name, sc in loaded for label in (name, *((f"{name}-free",) if _with_free(name, sc) else ()))]
    claims: list[Claim] = []
    run_dirs = {}
    with contextlib.ExitStack() as stack:
        claimed = {label: stack.enter_context(claim_run_dir(out / label, force)) for label in labels}
        for stem, make in HEAT_LAW_FIGURES.items():
            save_figure(make(), out / stem)

        def fly(scenario, label):
            ctrl = build(scenario)
            progress = progress_factory(label) if progress_factory else None
            data = run(scenario, ctrl, duration_s, seed=seed, progress=progress)
            verdict = attach_verdict(data)
            run_dir = save_run(data, claimed[label])
            for stem, fig in run_figures(data).items():
                save_figure(fig, run_dir / stem)
            run_dirs[label] = run_dir
            return data, verdict

        for name, scenario in loaded:
            data, verdict = fly(scenario, name)
            free_rows, free = [], None
            if _with_free(name, scenario):
                free, free_verdict = fly(free_space_scenario(scenario), f"{name}-free")
                free_rows = failed_run_claims(check_run(free), free_verdict)
                free = free if free_verdict.ok else None  # a crashed comparison measures nothing
            claims += failed_run_claims(check_run(data, free_run=free), verdict) + free_rows
    (out / "claims.md").write_text(claims_markdown(claims))
    (out / "claims.json").write_text(json.dumps([c.as_dict() for c in claims], indent=2))
    (out / "README.md").write_text(gallery_markdown(claims, run_dirs, out))
    return claims, run_dirs


def _with_free(name: str, scenario) -> bool:
    """Whether the scenario's claims need its POIs flown without its obstacles too."""
    return name == "obstacle" and bool(scenario.obstacles)


def failed_run_claims(claims: list[Claim], verdict) -> list[Claim]:
    """The claims of one run as they stand after its verdict: unchanged when it is OK; when it
    FAILED, every pass/fail claim becomes "no" and its measured figure ends with e.g. "; run
    FAILED (contact, bounds)" (the reasons in full are printed and in the gallery); a claim
    reported for comparison only stays reported."""
    if verdict.ok:
        return list(claims)
    return [
        dataclasses.replace(c, measured=f"{c.measured}; run {verdict.label}", holds=None if c.holds is None else False)
        for c in claims
    ]


def run_verdict(run_dir: Path):
    """The verdict recorded in a run folder's meta.json (None for a folder written without one)."""
    from sandbox.verdict import Verdict

    meta = json.loads((Path(run_dir) / "meta.json").read_text())
    return Verdict.from_dict(meta["verdict"]) if "verdict" in meta else None


def gallery_markdown(claims: list[Claim], run_dirs: dict[str, Path], out: Path) -> str:
    from sandbox.plots.paper import FIGURES_BY_SCENARIO, HEAT_LAW_FIGURES

    lines = [
        "# Reproduction gallery",
        "",
        "Made by `recon reproduce`. Every figure is drawn from the run",
        "log beside it; the claims are measured on the same logs.",
        "",
        "## Claims",
        "",
        claims_markdown(claims),
        "## The heat law (Figs. 2-4)",
        "",
    ]
    lines += [f"![{stem}]({stem}.png)" for stem in HEAT_LAW_FIGURES]
    for name, run_dir in run_dirs.items():
        rel = run_dir.relative_to(out)
        lines += ["", f"## {name}", ""]
        verdict = run_verdict(run_dir)
        if verdict is not None:
            lines += [f"`{verdict.line()}`", ""]
        lines += [f"![{stem}]({rel}/{stem}.png)" for stem in FIGURES_BY_SCENARIO.get(name, {})]
    return "\n".join(lines) + "\n"


def cmd_reproduce(args) -> int:
    if args.duration is not None and args.duration <= 0:
        raise CLIError(f"--duration must be positive, got {args.duration}")
    with output_folder(Path(args.out)) as out:  # removed again if a bad input is found below
        return _reproduce(args, out)


def _reproduce(args, out: Path) -> int:
    from sandbox.scenario import ScenarioError, load_scenario

    try:  # a --set for a controller no scenario flies is checked too
        overrides = parse_set(args.set)
        check_controller_sets(overrides, [load_scenario(name, overrides) for name in SCENARIOS])
    except (ScenarioError, KeyError) as exc:
        raise CLIError(str(exc.args[0]) if isinstance(exc, KeyError) and exc.args else str(exc)) from exc

    def progress_factory(name):
        if args.quiet:  # a bare "name:" header with no bar under it is an empty line
            return None
        print(f"{name}:", file=sys.stderr)
        return Progress()

    from sandbox.log import RunDirError

    try:
        claims, run_dirs = reproduce(
            out,
            args.controller,
            args.duration,
            overrides=parse_set(args.set),
            progress_factory=progress_factory,
            seed=args.seed,
            force=args.force,
        )
    except RunDirError as exc:  # a run folder holds a run (no --force) or another writer holds it
        raise CLIError(str(exc)) from exc
    except KeyError as exc:  # str(KeyError) quotes its message
        raise CLIError(str(exc.args[0]) if exc.args else repr(exc)) from exc
    except (TypeError, ValueError) as exc:
        raise CLIError(str(exc)) from exc
    print(claims_markdown(claims))
    rows = [c for c in claims if c.holds is not None]
    for kind, title in TABLES.items():
        part = [c for c in rows if c.table == kind]
        if part:
            missed = sorted({c.scenario for c in part if not c.holds})
            print(
                f"{title}: {sum(c.holds for c in part)} of {len(part)} hold"
                + (f' ("no" rows: {", ".join(missed)})' if missed else "")
            )
    verdicts = {name: run_verdict(run_dir) for name, run_dir in run_dirs.items()}
    for name, verdict in verdicts.items():
        print(f"{name}: {verdict.line()}")
    paper = [c for c in claims if c.table == "paper" and c.holds is not None]
    held = sum(c.holds for c in paper)
    crashed = [name for name, v in verdicts.items() if not v.ok]
    print(
        f"{held} of {len(paper)} paper claims hold, {len(paper) - held} do not; "
        f"{len(verdicts) - len(crashed)} of {len(verdicts)} runs OK"
        + (f" (FAILED: {', '.join(crashed)})" if crashed else "")
        + f"; gallery: {out}/README.md, table: {out}/claims.md, {out}/claims.json"
    )
    return EXIT_RUN_FAILED if crashed else EXIT_OK


def register(sub) -> None:
    p = sub.add_parser(
        "reproduce",
        help="fly the five scenarios (and the obstacle's POIs without the box); write "
        "the gallery and the claims tables",
        epilog=f"Each scenario's verdict is printed (sandbox/verdict.py); a FAILED run makes its "
        f"claims not hold. Exit status {EXIT_OK}: every run OK (claims may still fail: see "
        f"the table); {EXIT_RUN_FAILED}: some run FAILED; 2: a user error.",
    )
    p.add_argument("--out", default="runs/reproduce", help="output folder (default runs/reproduce)")
    p.add_argument(
        "--controller",
        help="controller for every scenario (default: each scenario's own behind the safety layer, "
        "e.g. safe-nmpc; --controller nmpc flies it bare)",
    )
    p.add_argument("--duration", type=float, help="simulated seconds per scenario (default: the scenario's)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--force",
        action="store_true",
        help="replace the runs already in OUT (otherwise refused, as `recon run` does; the folders are locked)",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a parameter for every scenario (heat.rate_factor=0.1) or a controller's setting "
        "(controller.safe-nmpc.cost_to_go='\"geodesic\"'); repeatable",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_reproduce)
