"""Sliders for the notebooks: the heat law's gains (the paper's Figs. 2-4) and one MPC weight.

Two layers, so that the lessons run headless without Jupyter:

- the drawing functions (`heat_law_figure`, `weight_flight`, `animation`) need only the core
  packages and return what they draw (a Figure, a run and its figure, a file path);
- the slider panels (`heat_law_sliders`, `weight_sliders`) wrap them in ipywidgets, an optional
  extra (``pip install -e '.[notebook]'``); `available()` says whether they can be built and
  `unavailable_reason()` what to install when they cannot.

A lesson's cell::

    from sandbox import widgets
    if widgets.available() and runtime.in_notebook():
        display(widgets.heat_law_sliders())
    else:
        print(widgets.unavailable_reason())
"""

from __future__ import annotations

import importlib.util
import math
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from sandbox.model import heat
from sandbox.params import HeatParams

if TYPE_CHECKING:
    from sandbox.log import RunData
    from sandbox.scenario import Scenario


@dataclass(frozen=True)
class SliderRange:
    """One slider: its range, step and starting value (the paper's value where it gives one).

    Attributes
    ----------
    name : str
        The keyword of the drawing function the slider drives.
    label : str
        What the slider shows beside it.
    low, high, step : float
        The slider's range and increment, in the quantity's unit.
    start : float
        The value the slider starts at.
    """

    name: str
    label: str
    low: float
    high: float
    step: float
    start: float

    def __post_init__(self) -> None:
        if not self.low <= self.start <= self.high or self.step <= 0:
            raise ValueError(
                f"slider {self.name!r}: need low <= start <= high and step > 0, got "
                f"[{self.low}, {self.high}] start {self.start} step {self.step}"
            )


#: The heat-law sliders: K_inc drives Fig. 2, K_sigma Fig. 3, K_dec and sigma Fig. 4 (paper's values).
HEAT_SLIDERS = (
    SliderRange("k_inc", "K_inc", 0.1, 3.0, 0.1, 1.0),
    SliderRange("k_sigma", "K_sigma", 0.1, 5.0, 0.1, 1.0),
    SliderRange("k_dec", "K_dec", 0.5, 10.0, 0.5, 3.0),
    SliderRange("sigma_m", "sigma [m]", 0.3, 3.0, 0.1, 1.5),
)
#: The MPC-weight slider: log10 of mpc.q_xi, the stage weight on every heat (the paper's 5000).
WEIGHT_SLIDER = SliderRange("log10_q_xi", "log10 q_xi", 1.0, 5.0, 0.25, math.log10(5000.0))


def available() -> bool:
    """True when ipywidgets is installed, so that the slider panels can be built."""
    return importlib.util.find_spec("ipywidgets") is not None


def unavailable_reason() -> str:
    """One line for a lesson to print where the sliders cannot be shown."""
    if not available():
        return "sliders skipped: ipywidgets is not installed (pip install -e '.[notebook]')"
    return "sliders skipped: not in a notebook (open the lesson with `jupyter lab` to move them)"


def heat_law_figure(
    k_inc: float = 1.0,
    k_sigma: float = 1.0,
    k_dec: float = 3.0,
    sigma_m: float = 1.5,
    xi: float = 0.8,
    l_max_m: float = 10.0,
    heat_params: HeatParams | None = None,
) -> Figure:
    """Figs. 2-4 side by side for one set of gains, the paper's curve beside each in grey.

    Parameters
    ----------
    k_inc : float
        K_inc of (6), the heating gain, 1/s (Fig. 2).
    k_sigma : float
        K_sigma of the well-width law sigma(xi) (Fig. 3), dimensionless.
    k_dec : float
        K_dec of (7), the cooling gain, 1/s (Fig. 4).
    sigma_m : float
        The well's width for Fig. 4, m (the paper's 1.5 m at xi = 0.8).
    xi : float
        The heat at which Fig. 4 draws h_dec.
    l_max_m : float
        l_max of (6), m; r = 1 / l_max.
    heat_params : HeatParams, optional
        sigma_min, sigma_max and the cooling law (normalised or not); the defaults if None.

    Returns
    -------
    matplotlib.figure.Figure
        Three panels; each panel's first line is the chosen gains, the second the paper's. The
        plotted arrays are the lines' data (``line.get_ydata()``).

    Raises
    ------
    ValueError
        A gain that is not positive, or a non-positive sigma or l_max.
    """
    for name, value in (("k_inc", k_inc), ("k_sigma", k_sigma), ("k_dec", k_dec), ("sigma_m", sigma_m)):
        if not value > 0:
            raise ValueError(f"{name} must be positive, got {value}")
    if not l_max_m > 0:
        raise ValueError(f"l_max_m must be positive, got {l_max_m}")
    h = heat_params or HeatParams()
    norm = h.gaussian_normalised
    fig, axes = plt.subplots(1, 3, figsize=(14, 3.6), layout="constrained")
    l_far = np.linspace(0.0, 1.5 * l_max_m, 300)
    l_near = np.linspace(0.0, 4.0 * max(sigma_m, 1.5), 300)
    xis = np.linspace(0.0, 1.0, 200)
    grey = {"color": "0.6", "ls": "--", "lw": 1}
    ax = axes[0]
    ax.plot(l_far, heat.h_inc(l_far, k_inc, l_max_m), label=f"$K_{{inc}}$ = {k_inc:g}")
    ax.plot(l_far, heat.h_inc(l_far, 1.0, l_max_m), label="paper, 1", **grey)
    ax.set(xlabel="planar distance l [m]", ylabel="$h_{inc}$ [1/s]", title="Fig. 2: heating (6)")
    ax = axes[1]
    ax.plot(xis, heat.sigma(xis, k_sigma, h.sigma_min_m, h.sigma_max_m), label=f"$K_\\sigma$ = {k_sigma:g}")
    ax.plot(xis, heat.sigma(xis, 1.0, h.sigma_min_m, h.sigma_max_m), label="paper, 1", **grey)
    ax.set(xlabel="heat $\\xi$", ylabel="$\\sigma$ [m]", title="Fig. 3: well width")
    ax = axes[2]
    ax.plot(
        l_near,
        heat.h_dec_at_sigma(l_near, xi, k_dec, sigma_m, norm),
        label=f"$K_{{dec}}$ = {k_dec:g}, $\\sigma$ = {sigma_m:g} m",
    )
    ax.plot(l_near, heat.h_dec_at_sigma(l_near, xi, 3.0, 1.5, norm), label="paper, 3 and 1.5 m", **grey)
    law = "normalised (printed)" if norm else "unnormalised (flown)"
    ax.set(xlabel="planar distance l [m]", ylabel="$h_{dec}$ [1/s]", title=f"Fig. 4: cooling (7), {law}")
    for ax in axes:
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    return fig


def weight_flight(
    q_xi: float = 5000.0, duration_s: float = 8.0, scenario: str = "distributed"
) -> tuple[RunData, Figure]:
    """Fly the default NMPC for a short while with the heat weight q_xi, and draw the path.

    Parameters
    ----------
    q_xi : float
        ``mpc.q_xi``, the stage weight on each POI's heat in cost (3) (the paper's 5000).
    duration_s : float
        Flight time, s of simulated time.
    scenario : str
        A scenario name or TOML path.

    Returns
    -------
    (RunData, matplotlib.figure.Figure)
        The run's log and its path figure, titled with the weight and the time-averaged summed heat.

    Raises
    ------
    ValueError
        A weight or duration that is not positive.
    """
    if not q_xi > 0 or not duration_s > 0:
        raise ValueError(f"q_xi and duration_s must be positive, got {q_xi} and {duration_s}")
    from sandbox.control.nmpc import NMPC, NMPCSettings, preset_params
    from sandbox.loop import run
    from sandbox.plots.run import path_figure
    from sandbox.scenario import load_scenario

    world: Scenario = load_scenario(scenario, {**preset_params("default"), "mpc.q_xi": float(q_xi)})
    log = run(world, NMPC(NMPCSettings.from_preset("default")), duration_s)
    mean_heat = float(np.mean(log.heat.sum(axis=1)))
    fig = path_figure(log, title=f"q_xi = {q_xi:.3g}: summed heat {mean_heat:.2f} on average over {duration_s:g} s")
    return log, fig


def animation(run: RunData, path: str | Path | None = None, **kw: Any) -> Path:
    """Write a run's top-view animation as a GIF (sandbox.plots.animate) and return its path.

    Parameters
    ----------
    run : RunData
        The log to animate.
    path : str or Path, optional
        The .gif to write; a new file in the system's temporary folder if None.
    **kw
        Passed to `sandbox.plots.animate.animate_run` (fps, speedup, trail_s, dpi).

    Returns
    -------
    Path
        The GIF. In a notebook, ``IPython.display.Image(filename=str(path))`` shows it inline.
    """
    from sandbox.plots.animate import animate_run

    if path is None:
        path = Path(tempfile.mkdtemp(prefix="recon-anim-")) / "run.gif"
    return animate_run(run, path, **kw)


def _slider(spec: SliderRange) -> Any:
    import ipywidgets

    return ipywidgets.FloatSlider(
        value=spec.start, min=spec.low, max=spec.high, step=spec.step, description=spec.label, continuous_update=False
    )


def _panel(draw, specs: tuple[SliderRange, ...]) -> Any:
    """A VBox of sliders over an Output that `draw(**values)` refills with a figure on each change."""
    if not available():
        raise ModuleNotFoundError(unavailable_reason(), name="ipywidgets")
    import ipywidgets

    sliders = {spec.name: _slider(spec) for spec in specs}
    out = ipywidgets.Output()

    def redraw(_change: Any = None) -> None:
        from IPython.display import display

        fig = draw(**{name: s.value for name, s in sliders.items()})
        out.clear_output(wait=True)
        with out:
            display(fig)
        plt.close(fig)

    for s in sliders.values():
        s.observe(redraw, names="value")
    redraw()
    box = ipywidgets.VBox([ipywidgets.HBox(list(sliders.values())), out])
    box.sliders = sliders  # for tests and for students: panel.sliders["k_dec"]
    box.output = out
    return box


def heat_law_sliders(heat_params: HeatParams | None = None) -> Any:
    """K_inc, K_sigma, K_dec and sigma sliders over Figs. 2-4 (`heat_law_figure`), redrawn on release.

    Parameters
    ----------
    heat_params : HeatParams, optional
        sigma_min, sigma_max and the cooling law; the defaults if None.

    Returns
    -------
    ipywidgets.VBox
        The panel; ``panel.sliders`` maps each keyword of `heat_law_figure` to its slider.

    Raises
    ------
    ModuleNotFoundError
        ipywidgets is not installed (the message says how to install it).
    """

    def draw(**gains: float) -> Figure:
        return heat_law_figure(**gains, heat_params=heat_params)

    return _panel(draw, HEAT_SLIDERS)


def weight_sliders(duration_s: float = 8.0, scenario: str = "distributed") -> Any:
    """A slider on log10 of the heat weight q_xi that flies `weight_flight` again on release.

    Parameters
    ----------
    duration_s : float
        Each flight's simulated time, s (a few seconds of computing per flight).
    scenario : str
        A scenario name or TOML path.

    Returns
    -------
    ipywidgets.VBox
        The panel; ``panel.sliders["log10_q_xi"]`` is its slider.

    Raises
    ------
    ModuleNotFoundError
        ipywidgets is not installed (the message says how to install it).
    """

    def draw(log10_q_xi: float) -> Figure:
        return weight_flight(10.0**log10_q_xi, duration_s, scenario)[1]

    return _panel(draw, (WEIGHT_SLIDER,))


__all__ = [
    "HEAT_SLIDERS",
    "WEIGHT_SLIDER",
    "SliderRange",
    "animation",
    "available",
    "heat_law_figure",
    "heat_law_sliders",
    "unavailable_reason",
    "weight_flight",
    "weight_sliders",
]
